"""The loaded model slots: every model opened and checked once at start, degraded fallback, ensembles.

A slot whose model files do not all load is unavailable; its problems (file and what was expected)
are kept for health. A tier without a usable slot falls back to the nearest tier that has one, the
faster on a tie (``moderate`` missing: ``sparse``). A slot with several models runs them one after the
other (onnxruntime spinning off, so the sessions do not slow each other) and averages their class
probabilities; members that run at different input sizes (one file at several scales: a multi-scale
slot) are averaged at the first member's output size.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from common.errors import ConfigError, ModelError, TerrainError
from services.segmenter.model import SegmentationModel, decide, fit, to_probabilities
from services.segmenter.settings import TIERS, ModelSpec, SlotSpec, Tier

_Key = tuple[str, tuple[int, int] | None, object, object, tuple[str, ...], bool]


@dataclass(frozen=True, slots=True)
class SlotResult:
    """One segmented frame: ids (H, W) uint8, confidence (H, W) float32, the tier and models that ran, [ms]."""

    classes: NDArray[np.uint8]
    confidence: NDArray[np.float32]
    tier: Tier
    models: tuple[str, ...]
    latency_ms: float


@dataclass
class SlotSet:
    """The usable slots by tier, and the problems found while loading the others."""

    slots: dict[Tier, tuple[SegmentationModel, ...]]
    problems: list[str] = field(default_factory=list)

    @classmethod
    def load(cls, specs: dict[Tier, SlotSpec | None], threads: int = 2) -> SlotSet:
        """Open every model of every slot once (a file shared by two slots is one session); never raises
        for a bad model: the slot is left out and the reason is in ``problems``."""
        cache: dict[_Key, SegmentationModel | TerrainError] = {}
        slots: dict[Tier, tuple[SegmentationModel, ...]] = {}
        problems: list[str] = []
        spinning = sum(len(s.models) for s in specs.values() if s is not None) <= 1
        for tier in TIERS:
            spec = specs.get(tier)
            if spec is None:
                problems.append(f"slot {tier}: no model configured")
                continue
            loaded = [_open(m, threads, spinning, cache) for m in spec.models]
            errors = [str(x) for x in loaded if isinstance(x, TerrainError)]
            if errors:
                problems.append(f"slot {tier} unavailable: " + "; ".join(errors))
            else:
                slots[tier] = tuple(x for x in loaded if isinstance(x, SegmentationModel))
        return cls(slots, problems)

    def available(self) -> list[Tier]:
        return [t for t in TIERS if t in self.slots]

    def resolve(self, tier: Tier) -> Tier:
        """``tier`` if its slot is usable, else the nearest usable one (the faster on a tie).

        :raises ModelError: no slot is usable at all.
        """
        if tier in self.slots:
            return tier
        if not self.slots:
            raise ModelError("(all slots)", "no usable model: " + "; ".join(self.problems))
        rank = TIERS.index(tier)
        return min(self.slots, key=lambda t: (abs(TIERS.index(t) - rank), TIERS.index(t)))

    def names(self, tier: Tier) -> tuple[str, ...]:
        return tuple(m.name for m in self.slots[self.resolve(tier)])

    def predict(self, tier: Tier, rgb: NDArray[np.uint8]) -> SlotResult:
        """Segment ``rgb`` (H, W, 3) uint8 with the slot of ``tier`` (or its fallback).

        :raises InvalidInput: a bad image (see :meth:`SegmentationModel.predict`).
        :raises ModelError: no usable slot, or a model's output is malformed.
        """
        t0 = time.perf_counter()
        used = self.resolve(tier)
        models = self.slots[used]
        if len(models) == 1:
            classes, confidence = decide(models[0].scores(rgb), models[0].gives_probabilities)
        else:
            probs = [to_probabilities(m.scores(rgb), m.gives_probabilities) for m in models]
            mean = probs[0].copy()  # every member is (13, h, w): SegmentationModel checks its output
            for p in probs[1:]:
                mean += p if p.shape == mean.shape else resize_planes(p, mean.shape[1:])
            mean /= np.float32(len(probs))
            classes, confidence = decide(mean, True)
        classes, confidence = fit(classes, confidence, rgb.shape)
        return SlotResult(classes, confidence, used, tuple(m.name for m in models), (time.perf_counter() - t0) * 1e3)


def resize_planes(planes: NDArray[np.float32], size: tuple[int, ...]) -> NDArray[np.float32]:
    """(c, h, w) planes resized (bilinear) to ``size`` (H, W): an ensemble member that ran at another input
    size (a multi-scale slot) is averaged at the first member's output size."""
    h, w = size[:2]
    out = np.empty((planes.shape[0], h, w), np.float32)
    for c in range(planes.shape[0]):  # plane by plane: no (h, w, c) copies (a sixth of the time)
        cv2.resize(np.ascontiguousarray(planes[c], np.float32), (w, h), dst=out[c], interpolation=cv2.INTER_LINEAR)
    return out


def _open(spec: ModelSpec, threads: int, spinning: bool,
          cache: dict[_Key, SegmentationModel | TerrainError]) -> SegmentationModel | TerrainError:
    key: _Key = (str(spec.path), spec.input_size, spec.mean, spec.std, spec.classes, spinning)
    if key not in cache:
        try:
            cache[key] = SegmentationModel(spec.path, intra_op_num_threads=threads, mean=spec.mean, std=spec.std,
                                           input_size=spec.input_size, classes=spec.classes, spinning=spinning)
        except (ModelError, ConfigError) as e:
            cache[key] = e if isinstance(e, ModelError) else ModelError(str(spec.path), str(e))
    return cache[key]
