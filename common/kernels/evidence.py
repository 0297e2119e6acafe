"""Per-cell class evidence: decaying per-class sums of confidence, accumulated over camera frames."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from common.classes import N_CLASSES

F32 = NDArray[np.float32]


def decay_factor(dt_s: float, half_life_s: float) -> float:
    """Factor that halves evidence every ``half_life_s`` seconds."""
    return float(0.5 ** (max(dt_s, 0.0) / half_life_s))


def accumulate(evidence: F32, class_id: F32, confidence: F32, factor: float) -> F32:
    """New evidence (nx, ny, 13): the old decayed by ``factor``, plus each labelled cell's confidence
    added to its class. ``class_id`` / ``confidence`` (nx, ny) are NaN where the frame saw nothing.
    """
    out = evidence * np.float32(factor)
    accumulate_inplace(out, class_id, confidence)
    return out


def accumulate_inplace(evidence: F32, class_id: F32, confidence: F32) -> None:
    """Add each labelled cell's confidence to its class in ``evidence`` (nx, ny, 13), in place."""
    seen = np.flatnonzero(np.isfinite(class_id).ravel())  # each cell once: plain indexing adds safely
    flat = evidence.reshape(-1, evidence.shape[-1])
    flat[seen, class_id.ravel()[seen].astype(np.int64)] += np.nan_to_num(confidence.ravel()[seen], nan=1.0)


def summarize(evidence: F32, min_total: float = 1e-3) -> tuple[F32, F32]:
    """(class_id, class_confidence) per cell: the class with most evidence and its share of the total.

    NaN where the total evidence is below ``min_total`` (nothing seen, or all decayed).
    """
    total = evidence.sum(axis=2)
    best = evidence.argmax(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.take_along_axis(evidence, best[..., None], axis=2)[..., 0] / total
    known = total >= min_total
    return np.where(known, best, np.nan).astype(np.float32), np.where(known, share, np.nan).astype(np.float32)


def empty(shape: tuple[int, int]) -> F32:
    """No evidence for a grid of ``shape``."""
    return np.zeros((*shape, N_CLASSES), np.float32)
