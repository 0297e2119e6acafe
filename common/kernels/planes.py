"""Reductions over a stack of per-class planes ``(C, ...)``, written as whole-plane operations.

numpy's ``argmax`` over a short axis runs one small reduction per element (about 6 ms for
13 x 240 x 320 here); comparing whole planes one after another takes a fraction of that.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def argmax_planes(stack: NDArray[np.float32]) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Index of the largest plane per element (uint8; ties go to the lower index, as ``np.argmax``)
    and that largest value.

    :param stack: (C, ...) float32 with 1 <= C <= 255 planes; NaN-free.
    """
    if not 1 <= stack.shape[0] <= 255:
        raise ValueError(f"expected 1 to 255 planes, got {stack.shape[0]}")
    top = stack[0].copy()
    best = np.zeros(top.shape, np.uint8)
    for k in range(1, stack.shape[0]):
        gt = np.greater(stack[k], top).view(np.uint8)  # strict: a tie keeps the lower index
        best -= best * gt
        best += gt * np.uint8(k)
        np.maximum(top, stack[k], out=top)
    return best, top
