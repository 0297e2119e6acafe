"""``tta segment IMAGE... -o OUTDIR [--tier T]`` (offline segmentation to colour-coded PNGs) and the
dispatch of ``tta train-segmenter`` (whose torch imports stay inside :mod:`tools.segmentation.train`)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import cv2
import numpy as np

from common.classes import colorize, density
from common.errors import TerrainError
from common.settings import SegmenterTunables
from services.segmenter.core import load_slots, tier_for
from services.segmenter.settings import TIERS, SegmenterSettings
from tools.segmentation.data import read_rgb

log = logging.getLogger(__name__)


def segment_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tta segment", description="Segment images offline into Table-1 "
                                "colour-coded PNGs (OUTDIR/NAME.png), with the configured model slots.")
    p.add_argument("images", nargs="+", type=Path)
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    p.add_argument("--tier", choices=TIERS, help="force one slot (default: each image is first segmented by the "
                   "sparse slot, then again by the slot its density calls for, if that is another)")
    return p


def segment_main(argv: list[str]) -> int:
    a = segment_parser().parse_args(argv)
    slots = load_slots(SegmenterSettings().segmenter)
    if not slots.available():
        log.error("no usable model in any slot")
        return 1
    a.out.mkdir(parents=True, exist_ok=True)
    failed = 0
    for path in a.images:
        try:
            rgb = read_rgb(path)
            result = slots.predict(a.tier or "sparse", rgb)
            want = tier_for(density(result.classes), SegmenterTunables())
            if a.tier is None and slots.resolve(want) != result.tier:
                result = slots.predict(want, rgb)
        except TerrainError as e:
            log.error("%s", e if str(path) in str(e) else f"{path}: {e}")
            failed += 1
            continue
        out = a.out / f"{path.stem}.png"
        cv2.imwrite(str(out), np.ascontiguousarray(colorize(result.classes)[..., ::-1]))
        d = density(result.classes)
        log.info("%s -> %s: tier %s (%s), density %.3f, %.1f ms", path, out, result.tier, "+".join(result.models),
                 d, result.latency_ms)
    return 1 if failed else 0


def train_main(argv: list[str]) -> int:
    """``tta train-segmenter``: needs the ``train`` extra (torch, onnx)."""
    try:
        from tools.segmentation import train
    except ImportError as e:
        log.error("tta train-segmenter needs the train extra (pip install -e '.[train]'): %s", e)
        return 2
    return int(train.main(argv))
