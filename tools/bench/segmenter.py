"""``tta bench segmenter``: CPU latency of every model slot at 240x320 and 360x640 (2 onnxruntime threads
per model) and of the whole density switch on a simulated sequence whose density changes.

Frames are simulator camera images (rendered here, seed 0). At each size the slots' models run at that
size (their ``input_size`` is set to it), so the figure is the network's cost, not a resize. The switch
sequence is sparse -> moderate -> dense -> moderate -> sparse scenes (picked by true density among
150 rendered frames) at 5 Hz frame time, default tunables; its figure is the per-frame time of segmentation,
density and the switch update together.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from typing import Final

import cv2
import numpy as np
from numpy.typing import NDArray

from common.classes import density
from common.messages import Image
from common.settings import SegmenterTunables
from common.timing import median, percentile, timed, timed_each
from services.segmenter.core import FrameSegmenter
from services.segmenter.settings import TIERS, ModelSpec, SegmenterSettings, SlotSpec, Tier
from services.segmenter.slots import SlotSet
from services.segmenter.switch import DensitySwitch
from services.sim.rig import Rig
from services.sim.settings import SimParams
from tools.bench.base import Benchmark
from tools.datasets.sim import sample

SIZES: Final = ((240, 320), (360, 640))
TARGETS: Final = {"sparse_240x320_ms": 15.0, "moderate_240x320_ms": 80.0, "dense_240x320_ms": 150.0}
SEQ_FPS: Final = 5.0


def frames(n: int = 40) -> tuple[list[NDArray[np.uint8]], list[float]]:
    """``n`` simulator frames (240x320) and their true densities."""
    rig = Rig(SimParams(seed=0))
    out = [sample(rig, 0, i) for i in range(n)]
    return [f.rgb for f in out], [density(f.class_ids) for f in out]


def at_size(specs: dict[Tier, SlotSpec | None], size: tuple[int, int]) -> dict[Tier, SlotSpec | None]:
    """The slots with their first member run at ``size`` and every other member scaled with it (a
    multi-scale slot keeps its scales; sizes rounded to multiples of 8)."""
    def scaled(m: ModelSpec, ref: tuple[int, int] | None) -> ModelSpec:
        if m.input_size is None or ref is None:
            return m.model_copy(update={"input_size": size})
        hw = tuple(max(8, 8 * round(size[k] * m.input_size[k] / ref[k] / 8)) for k in (0, 1))
        return m.model_copy(update={"input_size": hw})

    return {t: None if s is None else SlotSpec(models=tuple(scaled(m, s.models[0].input_size) for m in s.models))
            for t, s in specs.items()}


def _median_ms(fn: Callable[[], object], repeat: int, warmup: int = 10) -> float:
    """Steady-state median: the first runs after loading a session allocate and are slower."""
    return median(timed(fn, repeat, warmup))


def _image(rgb: NDArray[np.uint8], i: int) -> Image:
    """A frame as the Image message the segmenter receives."""
    return Image(stamp_ns=i + 1, frame_id="camera_front", camera="front", rgb=rgb, K=np.eye(3), dist=np.zeros(5),
                 T_odom_camera=np.eye(4))


def sequence(images: list[NDArray[np.uint8]], dens: list[float],
             per_phase: int) -> tuple[list[NDArray[np.uint8]], list[float]]:
    """Scenes ordered low -> moderate -> high -> moderate -> low density, ``per_phase`` frames each, and their
    true densities; "moderate" are the frames nearest to the middle of the moderate band (0.375)."""
    order = np.argsort(dens)
    low, high = order[:per_phase], order[-per_phase:]
    mid = np.argsort(np.abs(np.asarray(dens) - 0.375))[:per_phase]
    idx = [int(i) for phase in (low, mid, high, mid, low) for i in phase]
    return [images[i] for i in idx], [dens[i] for i in idx]


def run(quick: bool = False) -> dict[str, float]:
    params = SegmenterSettings().segmenter
    specs = params.resolved_slots()
    images, dens = frames(20 if quick else 150)
    repeat = 3 if quick else 20
    fig: dict[str, float] = {}
    for h, w in SIZES:
        slots = SlotSet.load(at_size(specs, (h, w)), threads=params.threads)
        rgb = np.asarray(cv2.resize(images[0], (w, h), interpolation=cv2.INTER_LINEAR), np.uint8)
        for tier in TIERS:  # NaN: the tier has no usable slot
            fig[f"{tier}_{h}x{w}_ms"] = _median_ms(partial(slots.predict, tier, rgb), repeat) \
                if tier in slots.slots else float("nan")
    seg = FrameSegmenter(SlotSet.load(specs, threads=params.threads), SegmenterTunables())
    seq, seq_dens = sequence(images, dens, 2 if quick else 6)
    msgs = [_image(rgb, i) for i, rgb in enumerate(seq)]
    per_frame, _ = timed_each(lambda i: seg.segment(msgs[i], i / SEQ_FPS), len(msgs))
    used = {t: seg.tiers.get(t, 0) for t in TIERS}
    fig["switch_seq_frames"] = float(len(seq))
    fig["switch_seq_median_ms"] = median(per_frame)
    fig["switch_seq_p95_ms"] = percentile(per_frame, 95)
    fig["switch_seq_max_ms"] = float(np.max(per_frame))
    fig["switch_seq_switches"] = float(seg.switch_count)
    for t in TIERS:
        fig[f"switch_seq_frames_{t}"] = float(used[t])
    n = len(seq) // 5
    for k, phase in enumerate(("low", "moderate", "high")):
        fig[f"switch_seq_true_density_{phase}_mean"] = float(np.mean(seq_dens[k * n:(k + 1) * n]))
    sw2 = DensitySwitch(SegmenterTunables())
    fig["switch_update_us"] = _median_ms(lambda: sw2.update(0.3, time.monotonic()), 200) * 1e3
    return fig


FIGURES = {
    **{f"{t}_{h}x{w}_ms": f"slot {t} (models, class decision) at {h}x{w} [ms]" for h, w in SIZES for t in TIERS},
    "switch_seq_frames": "frames in the changing-density sequence",
    "switch_seq_median_ms": "FrameSegmenter.segment per frame (slot, density, switch), median [ms]",
    "switch_seq_p95_ms": "the same, p95 [ms]",
    "switch_seq_max_ms": "the same, max [ms]",
    "switch_seq_switches": "tier changes over the sequence",
    **{f"switch_seq_frames_{t}": f"frames the {t} slot segmented" for t in TIERS},
    **{f"switch_seq_true_density_{ph}_mean": f"mean true density of the {ph} phase" for ph in ("low", "moderate",
                                                                                               "high")},
    "switch_update_us": "DensitySwitch.update alone [us]",
}

BENCHMARK = Benchmark("segmenter", "model slots at two sizes, the density switch on a sequence", FIGURES,
                      TARGETS, run)
