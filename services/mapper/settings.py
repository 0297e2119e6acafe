"""Mapper settings (env ``TTA_*``, nested with ``__``, e.g. ``TTA_MAPPER__ELEVATION__RESOLUTION_M=0.1``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from common.elevation import ElevationParams
from common.settings import HttpSettings, ServiceSettings


class MapperParams(BaseModel):
    """Map size, filter constants, sensor noise models and input limits (defaults in docs/mapper.md)."""

    model_config = ConfigDict(extra="forbid")

    elevation: ElevationParams = Field(ElevationParams(), description="map size and filter constants")
    # motion
    motion_variance_m2_per_m: float = Field(1e-4, ge=0.0, description="variance growth per metre driven")
    time_variance_m2_per_s: float = Field(0.0, ge=0.0, description="variance growth per second")
    # visibility clearing (LiDAR rays)
    visibility: bool = True
    # sensor noise
    lidar_range_sigma_m: float = Field(0.03, gt=0.0, description="VLP-16 range noise")
    lidar_angular_sigma_rad: float = Field(0.001, ge=0.0)
    stereo_baseline_m: float = Field(0.12, gt=0.0, description="ZED-2")
    stereo_disparity_sigma_px: float = Field(0.15, gt=0.0, description="ZED-2")
    stereo_focal_px: float = Field(500.0, gt=0.0, description="for stereo/depth clouds, which carry no K")
    # inputs
    max_points: int = Field(2_000_000, ge=1, description="clouds larger than this are rejected")
    nonfinite_points: Literal["reject", "drop"] = Field(
        "reject", description="a cloud with NaN/Inf points is rejected whole, or those points are dropped")
    depth_inputs: bool = Field(True, description="integrate camera depth images (False: LiDAR and stereo only)")
    depth_stride: int = Field(2, ge=1, description="use every n-th depth pixel in each direction")
    depth_max_range_m: float = Field(10.0, gt=0.0)
    depth_independent_points: int = Field(
        8, ge=1, description="points of one depth image in one cell that count as independent (neighbouring "
                             "stereo pixels share their matching window, so their errors are correlated)")
    sgbm_num_disparities: int = Field(64, ge=16, multiple_of=16)
    sgbm_block_size: int = Field(9, ge=1, description="matching window side [px] (odd)")
    sgbm_uniqueness_ratio: int = Field(40, ge=0, le=100,
                                       description="margin [%] by which a match's cost must beat the runner-up")
    sgbm_min_texture: float = Field(8.0, ge=0.0, description="grey-level std over the matching window below "
                                                            "which a match is dropped (flat patches match anywhere)")
    sgbm_prefilter_sigma_px: float = Field(1.5, ge=0.0, le=5.0, description="Gaussian blur [px] of both images "
                                           "before matching, against pixel-wise sensor noise (0: none)")
    sgbm_disparity_sigma_px: float = Field(
        2.0, gt=0.0, description="disparity deviation of a kept match [px]: the RMS error of the matches the "
                                 "filters keep, outliers included (2.2 px measured on the simulator's photometric "
                                 "pairs, whose core is 0.5 px: docs/mapper.md)")
    sgbm_max_range_m: float = Field(3.0, gt=0.0, description="stereo-pair points farther than this are dropped "
                                                            "(at f B = 24 px m, 3 m is 8 px of disparity)")
    # features
    step_radius_cells: int = Field(
        1, ge=0, description="0: step to the 4-neighbours; >0: highest minus lowest in the (2r+1)^2 window")
    roughness_radius_cells: int = Field(1, ge=1)
    slope_radius_cells: int = Field(
        3, ge=0, le=10, description="0: slope from central differences; >0: from a plane fitted over the (2r+1)^2 "
                                    "window, weighted by the cells' inverse height variances")
    slope_edge_aware: bool = Field(
        True, description="the plane fit's window, of the nine of its size that hold the cell (centred, or r cells "
                          "off along either axis or both), that fits its heights best (an off-centre one must fit "
                          "twice as well): a cell next to a step takes the slope of its own side (false: always "
                          "the centred window)")
    slope_variance_floor_m2: float = Field(
        4e-4, ge=0.0, description="added to each cell's variance for the plane fit's weights: the terrain's own "
                                  "departure from a plane, so a few very certain cells do not outweigh the rest")


class MapperSettings(ServiceSettings):
    """Everything the mapper process reads at start."""

    http: HttpSettings = HttpSettings(port=8081)
    mapper: MapperParams = MapperParams()
