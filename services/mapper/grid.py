"""The mapper's per-cell state: a robot-centric grid of running height statistics.

Foundation model: per cell the mean of every point that fell into it, merged batch-wise (Chan's
parallel variance update), with the variance of that mean. The probabilistic map replaces it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from common import layers as L
from common.geometry import GridGeometry, shifted
from common.kernels.raster import cell_stats


class HeightGrid:
    """Mean height, spread, count, source bits and last-update time per cell of a moving grid."""

    def __init__(self, geom: GridGeometry, sensor_sigma_m: float) -> None:
        self.geom = geom
        self.sensor_var = sensor_sigma_m**2
        n = geom.shape
        self.count = np.zeros(n, np.float64)
        self.mean = np.full(n, np.nan, np.float64)
        self.m2 = np.zeros(n, np.float64)
        self.sources = np.zeros(n, np.uint32)
        self.updated_s = np.full(n, np.nan, np.float64)

    def recenter(self, center_xy_m: tuple[float, float]) -> bool:
        """Move the grid so it is centred at ``center_xy_m``; keep the overlap, clear what enters."""
        new = GridGeometry.centered(center_xy_m, self.geom.length_m, self.geom.resolution_m, self.geom.frame_id)
        dx, dy = self.geom.shift_cells(new)
        if dx == 0 and dy == 0:
            return False
        self.count = shifted(self.count, dx, dy, 0.0)
        self.mean = shifted(self.mean, dx, dy, np.nan)
        self.m2 = shifted(self.m2, dx, dy, 0.0)
        self.sources = shifted(self.sources, dx, dy, 0)
        self.updated_s = shifted(self.updated_s, dx, dy, np.nan)
        self.geom = new
        return True

    def integrate(self, points_odom: NDArray[np.floating], source_bit: int, now_s: float) -> int:
        """Fuse a batch of points [m, odom]; returns the number of cells touched."""
        st = cell_stats(points_odom, self.geom)
        if len(st.cells) == 0:
            return 0
        count, mean, m2 = self.count.ravel(), self.mean.ravel(), self.m2.ravel()
        n_a = count[st.cells]
        mean_a = np.where(n_a > 0, mean[st.cells], 0.0)
        n_b = st.n_points.astype(np.float64)
        mean_b = st.sum_z / n_b
        m2_b = np.maximum(st.sum_z2 - n_b * mean_b**2, 0.0)
        n = n_a + n_b
        delta = mean_b - mean_a
        mean[st.cells] = mean_a + delta * n_b / n
        m2[st.cells] = np.where(n_a > 0, m2[st.cells] + m2_b + delta**2 * n_a * n_b / n, m2_b)
        count[st.cells] = n
        self.sources.ravel()[st.cells] |= np.uint32(1 << source_bit)
        self.updated_s.ravel()[st.cells] = now_s
        return len(st.cells)

    def layers(self, now_s: float) -> dict[str, NDArray[np.float32]]:
        """The map's base layers (elevation, variance of the mean, n_points, sources, age_s)."""
        known = self.count > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            var = np.where(known, (self.m2 / np.maximum(self.count, 1) + self.sensor_var) / self.count, np.nan)
        return {
            L.ELEVATION: self.mean.astype(np.float32),
            L.VARIANCE: var.astype(np.float32),
            L.N_POINTS: self.count.astype(np.float32),
            L.SOURCES: np.where(known, self.sources, np.nan).astype(np.float32),
            L.AGE_S: (now_s - self.updated_s).astype(np.float32),
        }
