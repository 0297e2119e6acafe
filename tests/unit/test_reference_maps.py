"""The plain per-cell mean reference of tta eval (tools/reference_maps.py)."""

from __future__ import annotations

import numpy as np
import pytest

from common.geometry import GridGeometry
from tools.reference_maps import RunningMean


def test_the_running_mean_is_inverse_variance_weighted_and_cut_out_on_any_aligned_grid() -> None:
    ref = RunningMean((0.0, 0.0, 4.0, 4.0), 0.1)
    ref.add(np.array([[1.0, 1.0, 0.2], [1.01, 0.99, 0.4], [3.0, 2.0, 1.0]]), np.array([1e-4, 3e-4, 1e-4]))
    g = GridGeometry.centered((1.0, 1.0), (1.0, 1.0), 0.1)  # a robot-centric window on the same lattice
    e = ref.elevation_on(g)
    ix, iy = g.index_of(np.array([1.0, 1.0]))
    assert e[int(ix), int(iy)] == pytest.approx((0.2 / 1e-4 + 0.4 / 3e-4) / (1 / 1e-4 + 1 / 3e-4))
    assert np.isfinite(e).sum() == 1  # (3, 2) lies outside this window; empty cells are NaN
    far = ref.elevation_on(GridGeometry.centered((30.0, 30.0), (1.0, 1.0), 0.1))
    assert np.isnan(far).all()
    with pytest.raises(ValueError, match="resolution"):
        ref.elevation_on(GridGeometry.centered((1.0, 1.0), (1.0, 1.0), 0.05))
