"""The benchmark commands run and print every named figure (speed itself is not asserted here)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import REPO


def test_bench_mapper_prints_json_and_table() -> None:
    out = subprocess.run([sys.executable, "-m", "tta.cli", "bench", "mapper", "--quick"], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    fig = json.loads(out.stdout.strip().splitlines()[-1])
    for k in ("scan_integrate_ms", "scan_reference_pointwise_ms", "cloud_big_integrate_ms", "features_200x200_ms",
              "features_1000x1000_ms", "points_per_s_millions"):
        assert fig[k] > 0, k
    assert any(line.startswith("scan_integrate_ms ") for line in out.stdout.splitlines())  # the table
