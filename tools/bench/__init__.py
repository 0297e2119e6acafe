"""The benchmarks behind ``tta bench NAME``: one registry, one way to run and report.

Each benchmark module defines ``BENCHMARK``, a :class:`Benchmark` that declares its figures (name ->
what and in which unit) and the targets some of them must stay under, and a ``run(quick)`` that
measures with :mod:`common.timing` on the services' own cores. :func:`main` looks the name up,
checks that the run returned exactly the declared figures, and prints a table and one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Mapping, Sequence

from tools.bench.base import Benchmark

__all__ = ["REGISTRY", "Benchmark", "get", "main", "table"]


def _mapper() -> Benchmark:
    from tools.bench import mapper
    return mapper.BENCHMARK


def _fuser() -> Benchmark:
    from tools.bench import fuser
    return fuser.BENCHMARK


def _segmenter() -> Benchmark:
    from tools.bench import segmenter
    return segmenter.BENCHMARK


def _sim() -> Benchmark:
    from tools.bench import sim
    return sim.BENCHMARK


def _ros2() -> Benchmark:
    from tools.bench import ros2
    return ros2.BENCHMARK


def _foxglove() -> Benchmark:
    from tools.bench import foxglove
    return foxglove.BENCHMARK


def _links() -> Benchmark:
    from tools.bench import links
    return links.BENCHMARK


def _record() -> Benchmark:
    from tools.bench import record
    return record.BENCHMARK


#: Benchmark name -> loader (modules are imported only when their benchmark runs).
REGISTRY: Mapping[str, Callable[[], Benchmark]] = {
    "mapper": _mapper, "fuser": _fuser, "segmenter": _segmenter, "sim": _sim, "ros2": _ros2, "record": _record,
    "foxglove": _foxglove, "links": _links}


def get(name: str) -> Benchmark:
    """The benchmark called ``name``; KeyError listing the known ones."""
    if name not in REGISTRY:
        raise KeyError(f"unknown benchmark {name!r}; known: {', '.join(REGISTRY)}")
    return REGISTRY[name]()


def table(b: Benchmark, fig: Mapping[str, float]) -> str:
    """Figures, targets and whether each target is met, one line each."""
    lines = [f"{'figure':44s} {'value':>12s} {'target':>10s}  what"]
    for k, v in fig.items():
        t = b.targets.get(k)
        mark = "" if t is None else ("  ok" if v < t else "  MISSED")
        lines.append(f"{k:44s} {v:12.3f} {('< ' + format(t, 'g')) if t is not None else '':>10s}{mark:8s}"
                     f"{b.figures[k]}")
    return "\n".join(lines)


def soak_main(minutes: int) -> int:
    """``tta bench soak --minutes N``: one line per minute, then one JSON object of the series."""
    from tools.bench import soak

    def progress(line: str) -> None:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()

    series = soak.soak(minutes, progress=progress)
    sys.stdout.write(json.dumps({"bench": "soak", "minutes": minutes, **series}, allow_nan=False) + "\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``tta bench NAME [--quick]``: prints the table, then one JSON object of the figures; ``tta bench soak
    --minutes N`` prints per-minute series."""
    ap = argparse.ArgumentParser(prog="tta bench", description="speed figures on this machine")
    ap.add_argument("name", choices=[*REGISTRY, "soak"])
    ap.add_argument("--quick", action="store_true", help="smoke run: few repeats, smaller inputs")
    ap.add_argument("--minutes", type=int, default=10, help="soak: minutes to run (default 10)")
    a = ap.parse_args(argv)
    if a.name == "soak":
        if a.minutes < 1:
            ap.error("--minutes must be at least 1")
        return soak_main(a.minutes)
    b = get(a.name)
    fig = b.measure(a.quick)
    sys.stdout.write(table(b, fig) + "\n" + json.dumps({"bench": b.name, **fig}) + "\n")
    return 0
