"""Labelling map cells from a semantic image (pinhole projection of each cell's surface point)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.classes import UNKNOWN
from common.geometry import GridGeometry
from common.kernels.occlusion import visible_from
from common.kernels.projection import project_to_image


class CellLabels(NamedTuple):
    """Class id per cell (float32, NaN where the image says nothing) and its confidence."""

    class_id: NDArray[np.float32]
    confidence: NDArray[np.float32]


def label_cells(elevation: NDArray[np.float32], geom: GridGeometry, classes: NDArray[np.uint8],
                confidence: NDArray[np.float32] | None, K: NDArray[np.float64], dist: NDArray[np.float64],
                T_odom_camera: NDArray[np.float64]) -> CellLabels:
    """Project every known cell (x, y, elevation) into the image and read its class.

    Cells behind the camera, outside the image, hidden from the camera behind nearer terrain or an
    obstacle (:func:`common.kernels.occlusion.visible_from`), of unknown elevation or on an unknown
    pixel get NaN.
    """
    cid = np.full(geom.shape, np.nan, np.float32)
    conf = np.full(geom.shape, np.nan, np.float32)
    known = np.isfinite(elevation)
    if not known.any():
        return CellLabels(cid, conf)
    x, y = geom.cell_centers()
    pts = np.stack([x[known], y[known], elevation[known].astype(np.float64)], axis=1)
    proj = project_to_image(pts, K, dist, T_odom_camera, classes.shape[:2])
    hit = proj.valid
    if hit.any():  # every cell in front of the camera may hide another, also one outside the image
        front = proj.depth_m > 0
        seen = visible_from(np.asarray(T_odom_camera)[:3, 3], pts[front], step_m=geom.resolution_m)
        visible = np.zeros(len(pts), bool)
        visible[np.flatnonzero(front)[seen]] = True
        hit &= visible
    rows, cols = proj.row[hit], proj.col[hit]
    labels = classes[rows, cols]
    good = labels != UNKNOWN
    flat = np.flatnonzero(known.ravel())[hit][good]
    cid.ravel()[flat] = labels[good]
    conf.ravel()[flat] = confidence[rows, cols][good] if confidence is not None else 1.0
    return CellLabels(cid, conf)
