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


@pytest.mark.slow
def test_bench_links_quick_prints_every_key_kind_and_the_remote_streams() -> None:
    """The whole system for a few seconds: every stream kind the simulator feeds has bytes, the preview
    is smaller than the map it stands for, and its quantisation error is within the codec's bounds."""
    out = subprocess.run([sys.executable, "-m", "tta.cli", "bench", "links", "--quick"], cwd=REPO,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    fig = json.loads(out.stdout.strip().splitlines()[-1])
    for k in ("lidar_mb_s", "camera_images_mb_s", "odom_mb_s", "semantic_mb_s", "map_elevation_mb_s",
              "full_fused_mb_s", "remote_preview_mb_s", "health_mb_s", "dashboard_mb_s"):
        assert fig[k] > 0, k
    assert fig["remote_preview_mb_s"] < fig["full_fused_mb_s"] / 5
    assert 0 < fig["remote_preview_hz"] <= 3.0  # 2 Hz by default, whole-second bins may catch a third
    assert fig["preview_pairs"] >= 1 and fig["preview_error_t_fused"] <= 1 / 508 + 1e-6
    assert any(line.startswith("remote_preview_mb_s ") for line in out.stdout.splitlines())
