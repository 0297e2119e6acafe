"""Lowest ray height over a query point, against hand-computed ray geometry."""

from __future__ import annotations

import numpy as np
import pytest

from common.kernels.visibility import lowest_ray_height


def test_lowest_ray_height_by_hand() -> None:
    o = np.array([0.0, 0.0, 1.0])
    rays = np.array([[10.0, 0.0, 0.0], [5.0, 0.0, 0.5]])  # slopes -0.1 and -0.1, ending at 10 m and 5 m
    q = np.array([[2.0, 0.0], [6.0, 0.0], [9.95, 0.0], [11.0, 0.0], [0.0, 3.0]])
    out = lowest_ray_height(o, rays, q, bin_deg=0.5, beyond_m=0.1, step_m=0.05)
    assert out[0] == pytest.approx(0.8, abs=1e-5) and out[1] == pytest.approx(0.4, abs=1e-5)
    assert np.isinf(out[2])  # the ray ends within beyond_m of it
    assert np.isinf(out[3])  # past every ray's end
    assert np.isinf(out[4])  # no ray in that azimuth


def test_the_lowest_of_several_rays_counts() -> None:
    o = np.array([0.0, 0.0, 1.0])
    rays = np.array([[4.0, 0.0, 0.0], [4.0, 0.01, -1.0]])  # slopes -0.25 and -0.5
    assert lowest_ray_height(o, rays, np.array([[1.0, 0.0]]))[0] == pytest.approx(0.5, abs=1e-5)
