"""Segmentation accuracy: a confusion matrix over class ids and the figures derived from it (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.classes import N_CLASSES, NAMES, UNKNOWN


def confusion(truth: NDArray[np.uint8], pred: NDArray[np.uint8], n: int = N_CLASSES) -> NDArray[np.int64]:
    """(n, n + 1) counts: row = true class, column = predicted class, the last column = predicted unknown
    (255 or any id >= n, always an error). Pixels whose truth is 255 are left out."""
    if truth.shape != pred.shape:
        raise ValueError(f"truth {truth.shape} and prediction {pred.shape} differ in shape")
    keep = truth != UNKNOWN
    t = truth[keep].astype(np.int64)
    p = np.minimum(pred[keep].astype(np.int64), n)
    return np.bincount(t * (n + 1) + p, minlength=n * (n + 1)).reshape(n, n + 1)


@dataclass(frozen=True, slots=True)
class Scores:
    """Pixel accuracy, mean IoU over the classes present in the truth, and IoU per class (NaN if absent)."""

    pixel_accuracy: float
    mean_iou: float
    iou: dict[str, float]
    pixels: int


def scores(cm: NDArray[np.int64]) -> Scores:
    """Figures of a confusion matrix from :func:`confusion`."""
    n = cm.shape[0]
    tp = np.diag(cm[:, :n]).astype(np.float64)
    truth_total = cm.sum(axis=1).astype(np.float64)
    pred_total = cm[:, :n].sum(axis=0).astype(np.float64)
    union = truth_total + pred_total - tp
    present = truth_total > 0
    iou = np.where(present, tp / np.maximum(union, 1), np.nan)
    total = float(truth_total.sum())
    return Scores(pixel_accuracy=float(tp.sum() / total) if total else float("nan"),
                  mean_iou=float(np.nanmean(iou)) if present.any() else float("nan"),
                  iou={name: float(v) for name, v in zip(NAMES[:n], iou, strict=True)}, pixels=int(total))
