"""``tta bench segmenter --quick``: a table and one JSON line with every slot at both sizes and the switch."""

from __future__ import annotations

import json

import pytest

from tools.bench import main


@pytest.mark.slow
def test_bench_segmenter_quick(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["segmenter", "--quick"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    fig = json.loads(out[-1])
    assert fig["bench"] == "segmenter"
    for tier in ("sparse", "moderate", "dense"):
        for size in ("240x320", "360x640"):
            assert fig[f"{tier}_{size}_ms"] > 0
    assert fig["switch_seq_frames"] == 10 and fig["switch_seq_median_ms"] > 0
    assert sum(fig[f"switch_seq_frames_{t}"] for t in ("sparse", "moderate", "dense")) == 10
    assert "sparse_240x320_ms" in out[0] + "\n".join(out[1:])
