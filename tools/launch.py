"""Starting the whole system as a child process on free loopback ports (benchmarks, evaluation)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
from dataclasses import dataclass


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_ports(n: int, avoid: tuple[int, ...] = ()) -> int:
    """The first of ``n`` consecutive TCP ports on 127.0.0.1 that are all free right now and none of
    ``avoid`` (``tta up`` puts the mapper and segmenter on the API port + 1 and + 2)."""
    for _ in range(200):
        first = free_port()
        ports = range(first, first + n)
        if any(p in avoid or p > 65535 for p in ports):
            continue
        try:
            for p in ports[1:]:
                with socket.socket() as s:
                    s.bind(("127.0.0.1", p))
        except OSError:
            continue
        return first
    raise OSError(f"no {n} consecutive free ports on 127.0.0.1")


@dataclass
class System:
    """A running ``tta up``: its process, REST base URL and Zenoh router endpoint."""

    proc: subprocess.Popen[bytes]
    api: str
    router: str
    state: tempfile.TemporaryDirectory[str]

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(timeout=30)
        self.state.cleanup()
        return rc


def start_system(env: dict[str, str] | None = None, no_sim: bool = False) -> System:
    """``tta up`` with a throw-away state folder, its output discarded; ``env`` adds TTA_* settings."""
    router_port = free_port()
    api, router = free_ports(3, avoid=(router_port,)), f"tcp/127.0.0.1:{router_port}"
    state = tempfile.TemporaryDirectory(prefix="tta-")
    argv = [sys.executable, "-m", "tta.cli", "up", "--api", f"127.0.0.1:{api}", "--router", router,
            "--state-dir", state.name] + (["--no-sim"] if no_sim else [])
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "TTA_API_TOKEN": "local", **(env or {})})
    return System(proc, f"http://127.0.0.1:{api}", router, state)
