"""Grid-map layer names (DESIGN.md section 5). Layers are always addressed by these names."""

from __future__ import annotations

from typing import Final

ELEVATION: Final = "elevation"
VARIANCE: Final = "variance"
SLOPE_DEG: Final = "slope_deg"
STEP_M: Final = "step_m"
ROUGHNESS_M: Final = "roughness_m"
N_POINTS: Final = "n_points"
SOURCES: Final = "sources"
T_SLOPE: Final = "t_slope"
T_STEP: Final = "t_step"
T_ROUGHNESS: Final = "t_roughness"
T_GEOMETRIC: Final = "t_geometric"
#: T_g of the features at the one-sided 95 % bound of the cell's height noise (an extension: <= t_geometric).
T_GEOMETRIC_LOWER: Final = "t_geometric_lower"
CLASS_ID: Final = "class_id"
CLASS_CONFIDENCE: Final = "class_confidence"
T_APPEARANCE: Final = "t_appearance"
T_FUSED: Final = "t_fused"
AGE_S: Final = "age_s"

#: Every layer name the contract defines, in a stable order.
ALL: Final = (
    ELEVATION, VARIANCE, SLOPE_DEG, STEP_M, ROUGHNESS_M, N_POINTS, SOURCES, T_SLOPE, T_STEP,
    T_ROUGHNESS, T_GEOMETRIC, CLASS_ID, CLASS_CONFIDENCE, T_APPEARANCE, T_FUSED, AGE_S, T_GEOMETRIC_LOWER,
)

#: Layers the mapper publishes on ``map/elevation``.
ELEVATION_MAP: Final = (ELEVATION, VARIANCE, N_POINTS, SOURCES, AGE_S, SLOPE_DEG, STEP_M, ROUGHNESS_M)

#: Layers the fuser adds on ``map/fused`` (it republishes the elevation layers too).
FUSED_ONLY: Final = (T_SLOPE, T_STEP, T_ROUGHNESS, T_GEOMETRIC, T_GEOMETRIC_LOWER, CLASS_ID, CLASS_CONFIDENCE,
                     T_APPEARANCE, T_FUSED)

#: A cell is unknown when any of these is NaN.
BASIC: Final = (ELEVATION,)
