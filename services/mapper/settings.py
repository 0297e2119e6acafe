"""Mapper settings (env ``TTA_*``, nested with ``__``, e.g. ``TTA_MAPPER__RESOLUTION_M=0.1``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from common.elevation import ElevationParams
from common.settings import HttpSettings, ServiceSettings


class MapperParams(BaseModel):
    """Map size, filter constants, sensor noise models and input limits (defaults in docs/mapper.md)."""

    model_config = ConfigDict(extra="forbid")

    length_m: tuple[float, float] = (10.0, 10.0)
    resolution_m: float = Field(0.05, gt=0.0)
    # filter
    min_variance_m2: float = Field(1e-4, gt=0.0)
    max_variance_m2: float = Field(0.25, gt=0.0)
    mahalanobis_threshold: float = Field(2.5, gt=0.0)
    multi_height_noise_m2: float = Field(4e-4, ge=0.0, description="variance added per scan that saw it lower")
    top_band_sigmas: float = Field(5.0, gt=0.0, description="points this many sigmas below a cell's top are ground")
    motion_variance_m2_per_m: float = Field(1e-4, ge=0.0, description="variance growth per metre driven")
    time_variance_m2_per_s: float = Field(0.0, ge=0.0, description="variance growth per second")
    # visibility clearing (LiDAR rays)
    visibility: bool = True
    visibility_margin_m: float = Field(0.1, gt=0.0)
    visibility_window_m: float = Field(2.0, gt=0.0)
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
    sgbm_num_disparities: int = Field(64, ge=16, multiple_of=16)
    sgbm_block_size: int = Field(5, ge=1)
    # features
    step_radius_cells: int = Field(
        1, ge=0, description="0: step to the 4-neighbours; >0: highest minus lowest in the (2r+1)^2 window")
    roughness_radius_cells: int = Field(1, ge=1)

    @model_validator(mode="after")
    def _consistent(self) -> MapperParams:
        for length in self.length_m:
            if length <= 0 or abs(length / self.resolution_m - round(length / self.resolution_m)) > 1e-6:
                raise ValueError(f"length_m {length} must be a whole number of {self.resolution_m} m cells")
        if self.min_variance_m2 >= self.max_variance_m2:
            raise ValueError("min_variance_m2 must be below max_variance_m2")
        return self

    def elevation(self) -> ElevationParams:
        """The map core's parameters."""
        return ElevationParams(
            resolution_m=self.resolution_m, length_m=self.length_m, min_variance_m2=self.min_variance_m2,
            max_variance_m2=self.max_variance_m2, mahalanobis_threshold=self.mahalanobis_threshold,
            multi_height_noise_m2=self.multi_height_noise_m2, top_band_sigmas=self.top_band_sigmas,
            visibility_margin_m=self.visibility_margin_m, visibility_window_m=self.visibility_window_m)


class MapperSettings(ServiceSettings):
    """Everything the mapper process reads at start."""

    http: HttpSettings = HttpSettings(port=8081)
    mapper: MapperParams = MapperParams()
