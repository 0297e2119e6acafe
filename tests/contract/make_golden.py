"""Regenerate tests/data/golden/*.msgpack: run only for a deliberate wire-format change.

    python -m tests.contract.make_golden
"""

from __future__ import annotations

from pathlib import Path

from common.messages import encode
from tests.contract.examples import examples

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"


def main() -> None:
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for name, msg in examples().items():
        (GOLDEN / f"{name}.msgpack").write_bytes(encode(msg))


if __name__ == "__main__":
    main()
