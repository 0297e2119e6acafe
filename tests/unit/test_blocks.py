"""The 2 x 2 block grid that carries appearance evidence: lattice alignment and the way back to cells."""

from __future__ import annotations

import numpy as np
import pytest

from common.geometry import GridGeometry
from common.kernels.semantic import block_top, blocks_of, to_cells


def test_blocks_stay_on_the_global_lattice_when_the_map_moves_one_cell() -> None:
    a = blocks_of(GridGeometry.centered((0.0, 0.0), (1.0, 1.0), 0.05))
    b = blocks_of(GridGeometry.centered((0.05, 0.0), (1.0, 1.0), 0.05))  # moved by one cell in x
    assert a.geom.shape == b.geom.shape and a.sx != b.sx
    dx, dy = a.geom.shift_cells(b.geom)
    assert (dx, dy) in ((0, 0), (1, 0))  # a whole number of blocks
    cx = np.asarray(a.geom.cell_centers()[0])[:, 0]
    assert np.allclose((cx - 0.025) / 0.1, np.round((cx - 0.025) / 0.1))  # centres at 0.025 + k * 0.1


def test_block_top_is_the_highest_known_cell_and_spreads_back() -> None:
    g = GridGeometry(0.05, (5, 4), (0.0, 0.0))  # origin index 0: blocks start at cell 0
    b = blocks_of(g)
    elev = np.full((5, 4), np.nan, np.float32)
    elev[0, 0], elev[1, 1] = 0.1, 0.3
    top = block_top(elev, b)
    assert b.geom.shape == (2, 1) and top[0, 0] == pytest.approx(0.3) and np.isnan(top[1, 0])
    back = to_cells(top, b, g.shape)
    assert np.allclose(back[:2, :2], 0.3)
    assert np.isnan(back[4]).all() and np.isnan(back[:, 2:]).all()  # outside every block
