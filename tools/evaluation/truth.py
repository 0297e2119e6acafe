"""Ground truth on the map's own grid: true heights, classes, features and traversability."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common import layers as L
from common.geometry import GridGeometry
from common.kernels.features import compute_features
from common.kernels.traversability import appearance_score, fuse, geometric_score
from common.settings import Tunables
from services.mapper.core import features
from services.mapper.settings import MapperParams
from services.sim.world import World

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class Truth:
    """True layers sampled at the map's cell centres."""

    elevation: F32
    class_id: NDArray[np.uint8]
    features: dict[str, F32]
    t_fused: F32


def truth_on(geom: GridGeometry, world: World, t_s: float, tunables: Tunables,
             params: MapperParams | None = None) -> Truth:
    """Sample the true heightfield and classes (person at ``t_s``) at ``geom``'s cell centres and derive
    the features and the fused score with the same kernels and tunables as the system: the mapper's
    feature settings ``params`` (:func:`services.mapper.core.features`, unweighted), or without them the
    kernels' defaults (4-neighbour step, central-difference slope)."""
    x, y = geom.cell_centers()
    elev = np.asarray(world.height_at(x, y, t_s), np.float32)
    cls = np.asarray(world.class_at(x, y, t_s), np.uint8)
    feats = (compute_features(elev, geom.resolution_m) if params is None
             else features(elev, geom.resolution_m, params))
    g = geometric_score(feats[L.SLOPE_DEG], feats[L.STEP_M], feats[L.ROUGHNESS_M], tunables.traversability)
    t_a = appearance_score(cls, tunables.class_score_table())
    f = tunables.fusion
    return Truth(elev, cls, feats, fuse(g.t_geometric, t_a, f.mode, f.w_geometric, f.w_appearance))
