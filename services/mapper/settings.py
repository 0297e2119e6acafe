"""Mapper settings (env ``TTA_*``, nested with ``__``, e.g. ``TTA_MAPPER__RESOLUTION_M=0.1``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from common.settings import HttpSettings, ServiceSettings


class MapperParams(BaseModel):
    """The map's size and the input limits."""

    model_config = ConfigDict(extra="forbid")

    length_m: tuple[float, float] = (10.0, 10.0)
    resolution_m: float = Field(0.05, gt=0.0)
    max_points: int = Field(2_000_000, ge=1, description="clouds larger than this are rejected")
    nonfinite_points: Literal["reject", "drop"] = Field(
        "reject", description="a cloud with NaN/Inf points is rejected whole, or those points are dropped")
    range_sigma_m: float = Field(0.03, gt=0.0, description="LiDAR range noise (VLP-16) [m]")
    depth_stride: int = Field(2, ge=1, description="use every n-th depth pixel in each direction")
    depth_max_range_m: float = Field(10.0, gt=0.0)
    step_radius_cells: int = Field(0, ge=0, description="0: step to the 4-neighbours; >0: window max-min")
    roughness_radius_cells: int = Field(1, ge=1)

    @model_validator(mode="after")
    def _whole_cells(self) -> MapperParams:
        for L in self.length_m:
            if L <= 0 or abs(L / self.resolution_m - round(L / self.resolution_m)) > 1e-6:
                raise ValueError(f"length_m {L} must be a positive whole number of {self.resolution_m} m cells")
        return self


class MapperSettings(ServiceSettings):
    """Everything the mapper process reads at start."""

    http: HttpSettings = HttpSettings(port=8081)
    mapper: MapperParams = MapperParams()
