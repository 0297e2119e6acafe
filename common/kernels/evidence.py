"""Per-cell class evidence: decaying per-class sums of confidence, accumulated over camera frames.

Evidence is class-major, ``(13, nx, ny)`` float32: one plane per class, so that per-cell totals and the
winning class are a few whole-plane operations rather than 13-element reductions per cell.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.classes import N_CLASSES, UNKNOWN
from common.kernels.planes import argmax_planes

F32 = NDArray[np.float32]


class Summary(NamedTuple):
    """The winning class per cell (uint8, ``UNKNOWN`` = 255 where too little evidence) and its share."""

    class_id: NDArray[np.uint8]
    confidence: F32


def decay_factor(dt_s: float, half_life_s: float) -> float:
    """Factor that halves evidence every ``half_life_s`` seconds."""
    return float(0.5 ** (max(dt_s, 0.0) / half_life_s))


def empty(shape: tuple[int, int]) -> F32:
    """No evidence for a grid of ``shape``: zeros of shape ``(13, *shape)``."""
    return np.zeros((N_CLASSES, *shape), np.float32)


def add(evidence: F32, cells: NDArray[np.intp], class_id: NDArray[np.uint8], confidence: F32) -> None:
    """Add ``confidence[i]`` to class ``class_id[i]`` of flat cell ``cells[i]``, in place.

    Each cell may appear at most once (one frame labels a cell once): plain indexing then adds safely.
    """
    planes = evidence.reshape(N_CLASSES, -1)
    planes[class_id.astype(np.intp), cells] += confidence


def accumulate(evidence: F32, class_id: F32, confidence: F32, factor: float) -> F32:
    """New evidence: the old decayed by ``factor``, plus each labelled cell's confidence added to its
    class. ``class_id`` / ``confidence`` (nx, ny) are NaN where the frame saw nothing (NaN confidence = 1).
    """
    out = evidence * np.float32(factor)
    seen = np.flatnonzero(np.isfinite(class_id).ravel())
    add(out, seen, class_id.ravel()[seen].astype(np.uint8), np.nan_to_num(confidence.ravel()[seen], nan=1.0))
    return out


def totals(evidence: F32) -> F32:
    """Total evidence per cell (nx, ny)."""
    total: F32 = evidence.sum(axis=0)
    return total


def summarize(evidence: F32, min_total: float = 1e-3) -> Summary:
    """The class with most evidence per cell (ties go to the lower id) and its share of the total.

    ``UNKNOWN`` / NaN where the total evidence is below ``min_total`` (nothing seen, or all decayed).
    """
    total = totals(evidence)
    best, share = leaders(evidence, total)
    return mask_weak(best, share, total, min_total)


def leaders(evidence: F32, total: F32) -> tuple[NDArray[np.uint8], F32]:
    """(winning class, its share of the cell's ``total``) per cell, whatever the total; share is NaN at 0."""
    best, top = argmax_planes(evidence)
    with np.errstate(invalid="ignore", divide="ignore"):
        share: F32 = top / total
    return best, share


def mask_weak(best: NDArray[np.uint8], share: F32, total: F32, min_total: float) -> Summary:
    """``best`` / ``share`` with ``UNKNOWN`` / NaN where ``total < min_total``."""
    weak = total < np.float32(min_total)
    ids = np.maximum(best, weak.view(np.uint8) * np.uint8(UNKNOWN))
    conf = share.copy()
    conf[weak] = np.nan
    return Summary(ids, conf)
