"""Grid conventions and rigid transforms (common/geometry.py, docs/conventions.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import GeometryMismatch, InvalidInput
from common.geometry import GridGeometry, check_rigid, rot_y, rot_z, shifted, translation

#: Deliberately non-square, so that swapped axes cannot go unnoticed.
GEOM = GridGeometry(resolution_m=0.1, shape=(40, 25), origin_xy_m=(-2.0, -1.2))


def marker_at(geom: GridGeometry, xy: tuple[float, float]) -> tuple[int, int]:
    """Rasterise one marker at ``xy`` and return where it landed in the array."""
    grid = np.zeros(geom.shape, np.float32)
    ix, iy = geom.index_of(np.array(xy))
    grid[ix, iy] = 1.0
    (hit,) = np.argwhere(grid == 1.0)
    return int(hit[0]), int(hit[1])


def test_moving_a_marker_along_x_changes_only_the_first_index() -> None:
    start = marker_at(GEOM, (0.3, 0.2))
    moved = marker_at(GEOM, (0.3 + 0.5, 0.2))
    assert moved == (start[0] + 5, start[1])


def test_moving_a_marker_along_y_changes_only_the_second_index() -> None:
    start = marker_at(GEOM, (0.3, 0.2))
    moved = marker_at(GEOM, (0.3, 0.2 + 0.7))
    assert moved == (start[0], start[1] + 7)


def test_cell_centre_is_origin_plus_index_times_resolution() -> None:
    assert GEOM.center_of(0, 0) == (-2.0, -1.2)
    assert GEOM.center_of(3, 1) == pytest.approx((-2.0 + 0.3, -1.2 + 0.1))
    x, y = GEOM.cell_centers()
    assert x.shape == y.shape == GEOM.shape
    assert x[3, 1] == pytest.approx(-1.7) and y[3, 1] == pytest.approx(-1.1)
    assert np.all(np.diff(x, axis=0) > 0) and np.all(np.diff(x, axis=1) == 0)
    assert np.all(np.diff(y, axis=1) > 0) and np.all(np.diff(y, axis=0) == 0)


def test_index_of_and_center_of_round_trip() -> None:
    rng = np.random.default_rng(4)
    ix, iy = rng.integers(0, 40, 50), rng.integers(0, 25, 50)
    centres = np.column_stack(GEOM.center_of(ix, iy))
    jx, jy = GEOM.index_of(centres)
    assert np.array_equal(jx, ix) and np.array_equal(jy, iy)
    # Any point less than half a cell from a centre belongs to that cell.
    jitter = rng.uniform(-0.049, 0.049, centres.shape)
    kx, ky = GEOM.index_of(centres + jitter)
    assert np.array_equal(kx, ix) and np.array_equal(ky, iy)
    assert GEOM.contains(kx, ky).all()
    assert not GEOM.contains(np.array([-1, 40]), np.array([0, 0])).any()


@pytest.mark.parametrize("length", [(4.0, 3.0), (4.1, 2.9)])
def test_centered_puts_the_centre_cell_on_the_snapped_requested_point(length: tuple[float, float]) -> None:
    g = GridGeometry.centered((1.23, -0.47), length, 0.1)
    assert g.shape == (round(length[0] / 0.1), round(length[1] / 0.1))
    assert g.center_xy_m == pytest.approx((1.2, -0.5))
    ix, iy = g.index_of(np.array([1.23, -0.47]))
    assert (int(ix), int(iy)) == (g.shape[0] // 2, g.shape[1] // 2)
    # Cell centres lie on the lattice k * resolution.
    k = np.array(g.origin_xy_m) / 0.1
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)


def test_shifted_moves_content_by_whole_cells_and_fills_entering_cells_with_nan() -> None:
    grid = np.arange(5 * 4, dtype=np.float32).reshape(5, 4)
    before = grid.copy()
    out = shifted(grid, 2, -1)
    # out[ix, iy] = grid[ix + 2, iy - 1]
    assert out[0, 1] == grid[2, 0] and out[2, 3] == grid[4, 2]
    assert np.all(np.isnan(out[3:, :])) and np.all(np.isnan(out[:, 0]))
    assert np.count_nonzero(~np.isnan(out)) == 3 * 3
    assert np.array_equal(grid, before)
    assert np.all(np.isnan(shifted(grid, 5, 0)))


def test_shifted_keeps_world_content_in_place_when_the_map_moves() -> None:
    old = GridGeometry.centered((0.0, 0.0), (2.0, 1.0), 0.1)
    new = GridGeometry.centered((0.3, -0.2), (2.0, 1.0), 0.1)
    grid = np.full(old.shape, np.nan, np.float32)
    point = np.array([0.5, 0.1])
    grid[old.index_of(point)] = 7.0
    dx, dy = old.shift_cells(new)
    assert (dx, dy) == (3, -2)
    assert shifted(grid, dx, dy)[new.index_of(point)] == 7.0


@pytest.mark.parametrize(
    "T",
    [
        np.full((4, 4), np.nan),
        np.diag([2.0, 1.0, 1.0, 1.0]),  # not orthonormal
        np.diag([1.0, 1.0, -1.0, 1.0]),  # a reflection, det -1
        np.vstack((np.eye(4)[:3], [[0.0, 0.0, 1.0, 1.0]])),  # wrong last row
        np.eye(3),
    ],
)
def test_check_rigid_rejects_what_is_not_a_rigid_transform(T: np.ndarray) -> None:
    with pytest.raises(InvalidInput):
        check_rigid(T, "T_test")


def test_check_rigid_accepts_rotations_and_translations() -> None:
    T = translation(1.0, 2.0, 3.0) @ rot_z(0.7) @ rot_y(-0.2)
    assert np.array_equal(check_rigid(T, "T_test"), T)
    assert rot_z(math.pi / 2)[:3, :3] @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0])


def test_geometry_rejects_bad_resolution_and_shape() -> None:
    with pytest.raises(GeometryMismatch):
        GridGeometry(0.0, (2, 2), (0.0, 0.0))
    with pytest.raises(GeometryMismatch):
        GridGeometry(0.1, (0, 2), (0.0, 0.0))
