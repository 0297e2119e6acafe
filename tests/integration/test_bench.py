"""The benchmark commands run and print every named figure (speed itself is not asserted here)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import REPO


def test_bench_mapper_prints_json_and_table() -> None:
    out = subprocess.run([sys.executable, "-m", "tta.cli", "bench", "mapper", "--quick"], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    fig = json.loads(out.stdout.strip().splitlines()[-1])
    for k in ("scan_integrate_ms", "scan_reference_pointwise_ms", "cloud_big_integrate_ms", "features_200x200_ms",
              "features_1000x1000_ms", "points_per_s_millions", "blackbox_scan_p50_ms", "blackbox_cloud_big_p50_ms"):
        assert fig[k] > 0, k
    assert any(line.startswith("scan_integrate_ms ") for line in out.stdout.splitlines())  # the table


@pytest.mark.slow
def test_bench_soak_one_minute_reports_per_minute_series() -> None:
    """What CI runs of the soak: one minute of the whole system; the last line is the series as JSON."""
    out = subprocess.run([sys.executable, "-m", "tta.cli", "bench", "soak", "--minutes", "1"], cwd=REPO,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    fig = json.loads(out.stdout.strip().splitlines()[-1])
    assert fig["bench"] == "soak" and fig["minutes"] == 1
    assert len(fig["latency_p50_ms"]) == len(fig["latency_p99_ms"]) == 1 and fig["samples"][0] > 100
    assert 0 < fig["latency_p50_ms"][0] <= fig["latency_p99_ms"][0]
    assert {"fuser", "mapper", "segmenter", "sim", "router"} <= set(fig["rss_mb"])
    assert all(len(v) == 1 and v[0] > 10 for v in fig["rss_mb"].values())
    assert all(0 <= v[0] < 2.5 for v in fig["cpu_share"].values())
