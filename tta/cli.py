"""The ``tta`` command: ``tta up`` runs the whole system on one machine; other verbs run one part."""

from __future__ import annotations

import argparse
import json
import logging
import os
import secrets
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

from common.settings import ServiceSettings
from services.runtime import setup_logging
from tta.supervisor import Child, Supervisor

log = logging.getLogger("tta")


def host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def wait_for_port(host: str, port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.5)
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.1)
    return False


def default_state_dir(robot: str) -> Path:
    base = Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state"))
    return base / "tta" / robot


def build_children(a: argparse.Namespace, token: str) -> list[Child]:
    api_host, api_port = a.api
    common = {
        "TTA_ROBOT": a.robot,
        "TTA_ZENOH__MODE": "client",
        "TTA_ZENOH__CONNECT": json.dumps([a.router]),
        "TTA_HTTP__HOST": api_host,
        "PYTHONUNBUFFERED": "1",
    }
    state_dir = Path(a.state_dir) if a.state_dir else default_state_dir(a.robot)
    fuser_env = {**common, "TTA_HTTP__PORT": str(api_port), "TTA_API_TOKEN": token,
                 "TTA_FUSER__STATE_PATH": str(state_dir / "tunables.json")}
    if a.config:
        fuser_env["TTA_FUSER__INITIAL_CONFIG"] = str(Path(a.config).resolve())
    py = sys.executable
    live_host = "127.0.0.1" if api_host in ("0.0.0.0", "::", "") else api_host

    def livez(port: int) -> str:
        return f"http://{live_host}:{port}/livez"

    children = [
        Child("router", [py, "-m", "tta.cli", "router", "--listen", a.router], {"PYTHONUNBUFFERED": "1"}),
        Child("fuser", [py, "-m", "services.fuser"], fuser_env, live_url=livez(api_port)),
        Child("mapper", [py, "-m", "services.mapper"], {**common, "TTA_HTTP__PORT": str(api_port + 1)},
              live_url=livez(api_port + 1)),
        Child("segmenter", [py, "-m", "services.segmenter"], {**common, "TTA_HTTP__PORT": str(api_port + 2)},
              live_url=livez(api_port + 2)),
    ]
    if getattr(a, "ros2", False):
        children.append(Child("ros2", [py, "-m", "services.ros2"], {**common, "TTA_HTTP__PORT": str(api_port + 3)},
                              live_url=livez(api_port + 3)))
    if getattr(a, "foxglove", None):
        fx_host, fx_port = a.foxglove
        children.append(Child("foxglove", [py, "-m", "services.foxglove"],
                              {**common, "TTA_HTTP__PORT": str(api_port + 4), "TTA_FOXGLOVE__HOST": fx_host,
                               "TTA_FOXGLOVE__PORT": str(fx_port),
                               "TTA_FOXGLOVE__FUSER_URL": f"http://{live_host}:{api_port}"},
                              live_url=livez(api_port + 4)))
    if not a.no_sim:
        children.append(Child("sim", [py, "-m", "services.sim"], common))
    if getattr(a, "zenoh_credentials", None):
        creds = Path(a.zenoh_credentials).resolve()
        for c in children[1:]:  # each service its own user, so the router's access control can tell them apart
            c.env.update({"TTA_ZENOH__USER": c.name, "TTA_ZENOH__PASSWORD_FILE": str(creds / f"{c.name}.password")})
    return children


def cmd_up(a: argparse.Namespace) -> int:
    token = os.environ.get("TTA_API_TOKEN") or secrets.token_urlsafe(18)
    children = build_children(a, token)
    sup = Supervisor(children, watchdog_s=ServiceSettings().watchdog_s)
    router_host, router_port = host_port(a.router.split("/", 1)[1])
    children[0].start()
    if not wait_for_port(router_host, router_port, 15.0):
        log.error("the zenoh router did not open %s", a.router)
        sup.stop()
        return 1
    for c in children[1:]:
        c.start()
    api_host, api_port = a.api
    sys.stdout.write(f"tta is up for robot {a.robot!r}: dashboard http://{api_host}:{api_port}/\n")
    if "TTA_API_TOKEN" not in os.environ:
        sys.stdout.write(f"REST write token (set TTA_API_TOKEN to choose one): {token}\n")
    sys.stdout.flush()
    sup.run()
    return 0


def cmd_router(a: argparse.Namespace) -> int:
    from tta.router import main as router_main

    router_main(a.listen, a.config)
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tta", description="Real-time terrain traversability.")
    sub = p.add_subparsers(dest="verb", required=True)
    up = sub.add_parser("up", help="start router, segmenter, mapper, fuser (and the simulator) on this machine")
    up.add_argument("--no-sim", action="store_true", help="do not start the synthetic sensor source")
    up.add_argument("--ros2", action="store_true",
                    help="also start the ROS 2 bridge (TTA_ROS2__* settings, docs/ros2.md; needs the ros2 extra)")
    up.add_argument("--foxglove", type=host_port, nargs="?", const=("127.0.0.1", 8765), default=None,
                    metavar="HOST:PORT", help="also start the Foxglove bridge, its WebSocket server on HOST:PORT "
                    "(default 127.0.0.1:8765; read-only parameters, TTA_FOXGLOVE__* settings, docs/foxglove.md; "
                    "needs the foxglove extra)")
    up.add_argument("--robot", default="robot", help="robot name, the key prefix tta/<robot>/")
    up.add_argument("--router", default="tcp/127.0.0.1:7447", help="Zenoh router endpoint to listen on")
    up.add_argument("--api", type=host_port, default=("127.0.0.1", 8080),
                    help="REST API and dashboard HOST:PORT (mapper, segmenter, ros2 and foxglove bridge "
                         "health: PORT+1, +2, +3, +4)")
    up.add_argument("--config", help="tunables file (JSON or TOML, partial allowed) applied at start")
    up.add_argument("--state-dir", help="where the tunables persist (default ~/.local/state/tta/<robot>)")
    up.add_argument("--zenoh-credentials", metavar="DIR",
                    help="each child joins Zenoh as its own user (fuser, mapper, segmenter, ros2, foxglove, sim) "
                         "with the password in DIR/<user>.password (for a router with access control, "
                         "docs/security.md)")
    up.set_defaults(fn=cmd_up)
    r = sub.add_parser("router", help="run only a Zenoh router")
    r.add_argument("--listen", default="tcp/127.0.0.1:7447")
    r.add_argument("--config", type=Path, default=os.environ.get("TTA_ROUTER_CONFIG"),
                   help="Zenoh router config file (JSON5: TLS, user/password, access control; see docs/security.md); "
                        "--listen replaces its listen endpoints (default $TTA_ROUTER_CONFIG)")
    r.set_defaults(fn=cmd_router)
    sub.add_parser("sim", help="run only the simulated vehicle (see tta sim --help); tta sim dataset: "
                   "export a segmentation data set")
    sub.add_parser("bench", help="speed benchmarks on this machine (tta bench NAME [--quick]: a table + JSON)")
    sub.add_parser("eval", help="accuracy against the simulator's ground truth (see tta eval --help)")
    sub.add_parser("map", help="offline: map recorded point clouds (tta map FILE... -o OUT; see tta map --help)")
    sub.add_parser("replay", help="play ROS 1/2 bags onto our keys through the ROS 2 bridge's conversion, or a "
                   "tta record MCAP file onto its keys (tta replay FILE... [--rate R] [--loop]; see tta replay --help)")
    sub.add_parser("record", help="record our keys into an MCAP file, raw msgpack and Foxglove schemas "
                   "(tta record OUT.mcap [--duration S] [--keys KEYEXPR ...]; see tta record --help)")
    sub.add_parser("segment", help="offline: segment images to colour-coded PNGs (tta segment IMAGE... -o OUTDIR)")
    sub.add_parser("train-segmenter", help="train a segmentation network and export ONNX (needs the train extra)")
    return p


#: Verbs with parsers of their own (their options and ``--help`` pass through): verb -> entry point.
def _own_parser(verb: str) -> Callable[[list[str]], int] | None:
    if verb == "map":
        from tools.mapping import main as map_main
        return map_main
    if verb == "eval":
        from tools.evaluation.report import main as eval_main
        return eval_main
    if verb == "bench":
        from tools.bench import main as bench_main
        return bench_main
    if verb == "replay":
        from tools.replay import main as replay_main
        return replay_main
    if verb == "record":
        from tools.record import main as record_main
        return record_main
    if verb == "segment":
        from tools.segmentation.segment import segment_main
        return segment_main
    if verb == "train-segmenter":
        from tools.segmentation.segment import train_main
        return train_main
    return None


def main(argv: list[str] | None = None) -> int:
    setup_logging(os.environ.get("TTA_LOG_LEVEL", "info"))
    args = sys.argv[1:] if argv is None else list(argv)
    if args[:2] == ["sim", "dataset"]:
        from tools.datasets.sim import main as dataset_main

        return int(dataset_main(args[2:]))
    if args[:1] == ["sim"]:
        from services.sim.__main__ import main as sim_main

        return int(sim_main(args[1:]))
    entry = _own_parser(args[0]) if args else None
    if entry is not None:
        return int(entry(args[1:]))
    a = parser().parse_args(args)
    return int(a.fn(a))


if __name__ == "__main__":
    sys.exit(main())
