"""Settings of ``python -m services.sim``: ``TTA_*`` (robot, zenoh) plus ``TTA_SIM__*``.

Nested values use ``__``: ``TTA_SIM__CAMERA__STEREO=true``, ``TTA_SIM__LIDAR__RANGE_SIGMA_M=0.02``,
``TTA_SIM__DROP='["lidar@20s-35s"]'``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, computed_field, model_validator

from common.errors import ConfigError
from common.keys import CHUNK_PATTERN
from common.settings import ServiceSettings
from services.sim.courses import EXTENTS, CourseName
from services.sim.faults import Faults, stream_names
from services.sim.terrain import course_geometry

_NAME = CHUNK_PATTERN
CameraName = Literal["front", "right", "rear", "left"]
#: Yaw of each camera mount about the base's z axis [deg] (the paper's vehicle: front, right, rear).
MOUNT_YAW_DEG: dict[str, float] = {"front": 0.0, "right": -90.0, "rear": 180.0, "left": 90.0}
_DEFAULT_CAMERAS: list[CameraName] = ["front", "right", "rear"]


class LidarParams(BaseModel):
    """A VLP-16-like spinning LiDAR on a mast."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field("front", pattern=_NAME)
    n_beams: int = Field(16, ge=1, le=128)
    min_elevation_deg: float = Field(-15.0, ge=-89.0, le=0.0)
    max_elevation_deg: float = Field(15.0, ge=0.0, le=89.0)
    azimuth_step_deg: float = Field(0.2, ge=0.05, le=10.0, description="horizontal resolution [deg]")
    range_sigma_m: float = Field(0.03, ge=0.0, le=1.0, description="range noise, standard deviation [m]")
    max_range_m: float = Field(100.0, gt=0.0)
    mount_height_m: float = Field(0.8, gt=0.0, le=3.0, description="height above the base frame [m]")


class CameraParams(BaseModel):
    """ZED-2-like stereo cameras (RGB + depth of the left camera, optional rectified pairs)."""

    model_config = ConfigDict(extra="forbid")

    names: list[CameraName] = Field(default_factory=lambda: _DEFAULT_CAMERAS.copy(), min_length=1)
    width_px: int = Field(320, ge=16, le=1920)
    height_px: int = Field(240, ge=16, le=1080)
    focal_length_px: float | None = Field(None, gt=0.0, description="fx = fy [px]; default 200 * width_px / 320")
    pitch_down_deg: float = Field(20.0, ge=-45.0, le=80.0)
    mount_height_m: float = Field(0.6, gt=0.0, le=3.0)
    mount_offset_m: float = Field(0.3, ge=0.0, le=2.0, description="distance of each camera from the base's z axis")
    baseline_m: float = Field(0.12, gt=0.0, le=1.0)
    disparity_sigma_px: float = Field(0.15, ge=0.0, le=5.0)
    min_depth_m: float = Field(0.3, ge=0.0)
    max_depth_m: float = Field(10.0, gt=0.0)
    stereo: bool = Field(False, description="also publish rectified left/right pairs")
    style: Literal["photometric", "flat"] = Field(
        "photometric", description="photometric: materials, photographic textures, sun, shadows, sky, exposure and "
                                   "sensor effects drawn per run and per frame (services/sim/photometric.py); flat: "
                                   "the label colour of each class plus small texture offsets")
    texture_levels: int = Field(8, ge=0, le=40,
                                description="flat style: largest per-class texture offset [grey levels]")
    pixel_noise_levels: int = Field(2, ge=0, le=20, description="per-pixel sensor noise, uniform +- [levels]")
    brightness_amplitude: float = Field(0.04, ge=0.0, le=0.5, description="global lighting variation, +- share")
    brightness_period_s: float = Field(40.0, gt=0.0)

    @computed_field  # type: ignore[prop-decorator]
    @property
    def focal_px(self) -> float:
        return self.focal_length_px if self.focal_length_px is not None else 200.0 * self.width_px / 320.0

    @model_validator(mode="after")
    def _check(self) -> CameraParams:
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"camera names must be distinct, got {self.names}")
        if not self.min_depth_m < self.max_depth_m:
            raise ValueError("min_depth_m must be below max_depth_m")
        return self


class OdomParams(BaseModel):
    """Odometry drift: random walks per metre driven."""

    model_config = ConfigDict(extra="forbid")

    drift_xy_m_per_sqrt_m: float = Field(0.005, ge=0.0, le=1.0)
    drift_yaw_deg_per_sqrt_m: float = Field(0.05, ge=0.0, le=10.0)
    step_m: float = Field(0.05, gt=0.0, le=1.0, description="distance between drift increments [m]")


class SimParams(BaseModel):
    """What the simulated vehicle carries, where it drives, and which faults to inject."""

    model_config = ConfigDict(extra="forbid")

    seed: int = Field(0, ge=0, description="seed of the world and of every noise source")
    course: CourseName = Field("lanes", description="the terrain course: lanes (the first) or blocks")
    sensor_height_m: float | None = Field(None, ge=0.5, le=1.5,
                                          description="LiDAR mast height [m]; None = lidar.mount_height_m (0.8)")
    rate_hz: float = Field(10.0, gt=0.0, le=50.0, description="LiDAR scan and odometry rate [Hz]")
    # 3 Hz each: with the segmenter, mapper and fuser on 2 cores, 5 Hz each overloads the machine
    # (docs/simulator.md, "Timings")
    camera_rate_hz: float = Field(3.0, gt=0.0, le=30.0, description="rate of each camera [Hz], staggered")
    speed_mps: float = Field(0.5, ge=0.0, le=5.0, description="driving speed along the lap [m/s]")
    start_s_m: float = Field(0.0, ge=0.0, description="where on the lap the vehicle starts [m driven]")
    world_resolution_m: float = Field(0.02, ge=0.01, le=0.02, description="ground-truth cell size [m]")
    drop: list[str] = Field(default_factory=list, description="faults STREAM@T0s-T1s, e.g. lidar@20s-35s")
    lidar: LidarParams = LidarParams()
    camera: CameraParams = CameraParams()
    odom: OdomParams = OdomParams()

    @model_validator(mode="after")
    def _check(self) -> SimParams:
        try:
            self.faults()
            course_geometry(self.world_resolution_m, EXTENTS[self.course])
        except ConfigError as e:
            raise ValueError(str(e)) from e
        return self

    @property
    def lidar_height_m(self) -> float:
        """Height of the LiDAR above the base frame [m]: ``sensor_height_m`` when set, else the mount's."""
        return self.sensor_height_m if self.sensor_height_m is not None else self.lidar.mount_height_m

    def faults(self) -> Faults:
        """The fault windows of ``drop``; raises ConfigError on a bad spec or stream."""
        return Faults(self.drop, stream_names(self.camera.names))


class SimSettings(ServiceSettings):
    """``python -m services.sim`` settings: ``TTA_*`` plus ``TTA_SIM__RATE_HZ=...`` etc."""

    sim: SimParams = SimParams()
