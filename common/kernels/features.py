"""Geometric terrain features of an elevation grid: slope, step height, roughness.

Every kernel takes an elevation layer ``(nx, ny)`` [m] indexed ``[ix, iy]`` (axis 0 = +x, axis 1 = +y,
docs/conventions.md), where NaN means unknown, and returns a new float32 ``(nx, ny)`` layer in which
unknown input gives unknown (NaN) output, never 0. Cells outside the grid count as unknown. Inputs are
never modified.

Speed: the kernels are vectorised and run over blocks of whole rows (plus the rows their window needs),
so that temporaries stay in cache and below the allocator's mmap threshold instead of being page-faulted
in afresh on every call. This halves the time on large maps; the result equals that of one block (the
roughness window sums up to float64 rounding).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import TypeVar

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from common import layers
from common.errors import GeometryMismatch, InvalidInput
from common.kernels.plane_fit import slope_plane_deg

Grid = NDArray[np.float32]
FloatT = TypeVar("FloatT", np.float32, np.float64)

#: Fewest known heights in a window for a roughness value.
MIN_ROUGHNESS_SAMPLES = 3
#: Cells per block of rows (about 256 KiB of float32): a few temporaries of this size fit in L2.
BLOCK_CELLS = 65536


def _as_grid(elevation: ArrayLike) -> Grid:
    z = np.asarray(elevation, np.float32)
    if z.ndim != 2 or min(z.shape) < 1:
        raise GeometryMismatch("elevation", "a 2-D (nx, ny) array, nx, ny >= 1", z.shape)
    return z


def _check_radius(radius_cells: int) -> int:
    if isinstance(radius_cells, bool) or int(radius_cells) != radius_cells or radius_cells < 0:
        raise InvalidInput("radius_cells", f"expected an integer >= 0, got {radius_cells!r}")
    return int(radius_cells)


def _by_rows(kernel: Callable[[Grid], Grid], z: Grid, halo: int) -> Grid:
    """``kernel(z)`` computed over blocks of rows, each with ``halo`` extra rows on both sides.

    ``kernel`` must treat cells beyond its input as unknown and let a cell depend only on cells at most
    ``halo`` rows away; then the rows kept from each block equal those of ``kernel(z)``.
    """
    nx, ny = z.shape
    rows = max(BLOCK_CELLS // ny, 2 * halo, 1)
    if rows >= nx:
        return kernel(z)
    out = np.empty(z.shape, np.float32)
    for a in range(0, nx, rows):
        b = min(a + rows, nx)
        lo, hi = max(a - halo, 0), min(b + halo, nx)
        out[a:b] = kernel(z[lo:hi])[a - lo : b - lo]
    return out


def _nan_mask(z: Grid) -> Grid:
    """0 where ``z`` is finite, NaN elsewhere: adding it marks unknown cells (faster than masked writes)."""
    return np.multiply(z, np.float32(0.0))


# --- slope -------------------------------------------------------------------------------------------


def _twice_diff_1d(f: Grid) -> Grid:
    """Twice the height change per step along a flat run of heights, NaN-aware (see :func:`_slope_block`)."""
    d = np.subtract(f[1:], f[:-1])
    out = np.empty_like(f)
    np.fmax(d[1:], d[:-1], out=out[1:-1])
    out[1:-1] += np.fmin(d[1:], d[:-1])
    out[0] = 2 * d[0]
    out[-1] = 2 * d[-1]
    return out


def _slope_block(z: Grid, inv_2res: float) -> Grid:
    """Slope [deg] of a block.

    For a cell with forward and backward differences ``a`` and ``b`` (NaN where the cell or that
    neighbour is unknown), ``fmax(a, b) + fmin(a, b)`` is ``a + b`` (twice the central difference) when
    both are known, ``2a`` or ``2b`` when one is (fmax/fmin skip one NaN), and NaN when neither is. Along
    y the rows run as one flat array with a NaN column appended, so that rows cannot see each other.
    """
    nx, ny = z.shape
    sx = np.full(z.shape, np.nan, np.float32)
    if nx > 1:
        d = np.subtract(z[1:], z[:-1])
        np.fmax(d[1:], d[:-1], out=sx[1:-1])
        sx[1:-1] += np.fmin(d[1:], d[:-1])
        sx[0] = 2 * d[0]
        sx[-1] = 2 * d[-1]
    padded = np.full((nx, ny + 1), np.nan, np.float32)
    padded[:, :ny] = z
    sy = _twice_diff_1d(padded.ravel()).reshape(nx, ny + 1)[:, :ny]
    sx *= sx
    sx += sy * sy
    g = np.sqrt(sx, out=sx)
    g *= np.float32(inv_2res)
    np.arctan(g, out=g)
    g *= np.float32(180.0 / math.pi)
    return g


def slope_deg(elevation: NDArray[np.floating], resolution_m: float) -> Grid:
    """Terrain slope [deg] = ``degrees(atan(|grad z|))``.

    :param elevation: heights [m], float (nx, ny), NaN = unknown.
    :param resolution_m: cell size [m].
    :returns: float32 (nx, ny) in [0, 90). Each gradient component uses the central difference where both
        neighbours along its axis are known, the one-sided difference where only one is; the slope is NaN
        where the cell is unknown or has no known neighbour along x or along y.
    :raises GeometryMismatch: if ``elevation`` is not 2-D. :raises InvalidInput: if ``resolution_m <= 0``.
    """
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise InvalidInput("resolution_m", f"expected a finite value > 0, got {resolution_m!r}")
    return _by_rows(partial(_slope_block, inv_2res=0.5 / resolution_m), _as_grid(elevation), halo=1)


# --- step height -------------------------------------------------------------------------------------


def _step_block(z: Grid) -> Grid:
    out = np.full(z.shape, np.nan, np.float32)
    # fmax skips NaN, so an unknown neighbour (NaN difference) never wins and never becomes 0; a NaN cell
    # makes all its differences NaN.
    dx = np.abs(np.subtract(z[1:], z[:-1]))
    np.fmax(out[:-1], dx, out=out[:-1])
    np.fmax(out[1:], dx, out=out[1:])
    dy = np.abs(np.subtract(z[:, 1:], z[:, :-1]))
    np.fmax(out[:, :-1], dy, out=out[:, :-1])
    np.fmax(out[:, 1:], dy, out=out[:, 1:])
    return out


def step_m(elevation: NDArray[np.floating]) -> Grid:
    """Step height [m]: the largest absolute height difference to the known 4-neighbours.

    :param elevation: heights [m], float (nx, ny), NaN = unknown.
    :returns: float32 (nx, ny) >= 0; NaN where the cell is unknown or none of its 4-neighbours is known.
    :raises GeometryMismatch: if ``elevation`` is not 2-D.
    """
    return _by_rows(_step_block, _as_grid(elevation), halo=1)


def _window(radius_cells: int) -> NDArray[np.uint8]:
    return np.ones((2 * radius_cells + 1, 2 * radius_cells + 1), np.uint8)


def _step_window_block(z: Grid, radius_cells: int) -> Grid:
    kernel = _window(radius_cells)
    # fmax/fmin skip NaN: unknown cells become -inf / +inf and never win the window max / min. Replicating
    # the border adds no new values: a clamped index lies inside the same rectangular window.
    replicate = cv2.BORDER_REPLICATE
    hi = np.asarray(cv2.dilate(np.fmax(z, np.float32(-np.inf)), kernel, borderType=replicate), np.float32)
    hi -= np.asarray(cv2.erode(np.fmin(z, np.float32(np.inf)), kernel, borderType=replicate), np.float32)
    hi += _nan_mask(z)
    return hi


def step_window_m(elevation: NDArray[np.floating], radius_cells: int) -> Grid:
    """Step height over a window [m]: highest minus lowest known height in the (2r+1) x (2r+1) window.

    More robust than :func:`step_m` on noisy maps, where neighbour differences overstate steps.

    :param elevation: heights [m], float (nx, ny), NaN = unknown.
    :param radius_cells: window half-size r [cells], >= 0 (0 gives 0 on every known cell).
    :returns: float32 (nx, ny) >= 0; NaN where the cell is unknown. Unknown cells in the window are skipped.
    :raises GeometryMismatch: if ``elevation`` is not 2-D. :raises InvalidInput: on a bad radius.
    """
    r = _check_radius(radius_cells)
    return _by_rows(partial(_step_window_block, radius_cells=r), _as_grid(elevation), halo=r)


# --- roughness ---------------------------------------------------------------------------------------


def _box_sum(a: NDArray[np.uint8] | NDArray[np.float32], size: tuple[int, int], dtype: type[FloatT],
             squared: bool = False) -> NDArray[FloatT]:
    """Sum of ``a`` (or of ``a**2``) over each window of ``size``; cells beyond the border count as 0."""
    depth = cv2.CV_64F if dtype is np.float64 else cv2.CV_32F
    box = cv2.sqrBoxFilter if squared else cv2.boxFilter
    return np.asarray(box(a, depth, size, normalize=False, borderType=cv2.BORDER_CONSTANT), dtype)


def _roughness_block(z: Grid, radius_cells: int, reference_m: float) -> Grid:
    size = (2 * radius_cells + 1, 2 * radius_cells + 1)
    known = np.isfinite(z)
    # Heights about a known one, unknown -> 0 (fmax/fmin skip NaN; faster than a masked write).
    zc = np.subtract(z, np.float32(reference_m))
    neg = np.fmin(zc, np.float32(0.0))
    np.fmax(zc, np.float32(0.0), out=zc)
    zc += neg
    n = _box_sum(known.view(np.uint8), size, np.float32)
    # Window sums in float64: var = (s2 - s1^2 / n) / n cancels badly in float32.
    s1 = _box_sum(zc, size, np.float64)
    s2 = _box_sum(zc, size, np.float64, squared=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        s1 *= s1
        s1 /= n
        np.subtract(s2, s1, out=s1)
        s1 /= n
        var = s1.astype(np.float32)
        np.maximum(var, np.float32(0.0), out=var)
        out = np.sqrt(var, out=var)
        # ``enough`` is 1 where the window holds enough heights, else 0, so the mask's 0/0 gives NaN there.
        enough = cv2.threshold(n, MIN_ROUGHNESS_SAMPLES - 0.5, 1.0, cv2.THRESH_BINARY)[1]
        out += np.divide(_nan_mask(z), enough, out=enough)
    return out


def roughness_m(elevation: NDArray[np.floating], radius_cells: int = 1) -> Grid:
    """Roughness [m]: population standard deviation (ddof=0) of the known heights in the window.

    :param elevation: heights [m], float (nx, ny), NaN = unknown.
    :param radius_cells: window half-size r [cells], >= 0; the window is (2r+1) x (2r+1), cut at the border.
    :returns: float32 (nx, ny) >= 0; NaN where the cell is unknown or fewer than 3 heights in its window are.
    :raises GeometryMismatch: if ``elevation`` is not 2-D. :raises InvalidInput: on a bad radius.
    """
    r = _check_radius(radius_cells)
    z = _as_grid(elevation)
    known = np.isfinite(z)
    first = int(np.argmax(known))
    if not known.flat[first]:
        return np.full(z.shape, np.nan, np.float32)
    # One reference height for all blocks, so that the result does not depend on the blocking; any known
    # height works, it only keeps large altitudes out of the sums of squares.
    kernel = partial(_roughness_block, radius_cells=r, reference_m=float(z.flat[first]))
    return _by_rows(kernel, z, halo=r)


def compute_features(elevation: NDArray[np.floating], resolution_m: float, step_radius_cells: int = 0,
                     roughness_radius_cells: int = 1, slope_radius_cells: int = 0,
                     variance: NDArray[np.floating] | None = None, slope_edge_aware: bool = False) -> dict[str, Grid]:
    """All geometric feature layers of one elevation layer, keyed by :mod:`common.layers` names.

    :param elevation: heights [m], float (nx, ny), NaN = unknown.
    :param resolution_m: cell size [m].
    :param step_radius_cells: 0 = :func:`step_m` (4-neighbours), r > 0 = :func:`step_window_m` with radius r.
    :param roughness_radius_cells: window half-size of :func:`roughness_m` [cells].
    :param slope_radius_cells: 0 = :func:`slope_deg` (central differences), r > 0 =
        :func:`common.kernels.plane_fit.slope_plane_deg` over the (2r+1)^2 window, weighted by ``variance``.
    :param variance: height variance per cell [m^2] for the plane fit's weights (None: equal weights).
    :param slope_edge_aware: the plane fit's window, of the nine that hold the cell, that fits best
        (``slope_plane_deg(edge_aware=True)``), instead of the centred one.
    :returns: ``{SLOPE_DEG: [deg], STEP_M: [m], ROUGHNESS_M: [m]}``, each float32 (nx, ny).
    """
    r = _check_radius(step_radius_cells)
    rs = _check_radius(slope_radius_cells)
    z = _as_grid(elevation)
    return {
        layers.SLOPE_DEG: slope_deg(z, resolution_m) if rs == 0 else slope_plane_deg(z, resolution_m, rs, variance,
                                                                                       slope_edge_aware),
        layers.STEP_M: step_m(z) if r == 0 else step_window_m(z, r),
        layers.ROUGHNESS_M: roughness_m(z, roughness_radius_cells),
    }
