"""The simulated vehicle with its sensors: turns a capture instant into messages.

Every message of an instant ``t`` is a pure function of ``(seed, t)``: the world and the vehicle's true
pose come from ``t``, and each stream draws its noise from a generator seeded with
``[seed, stream, t in ns]``. Sensors look at the world from the *true* pose; the poses the messages carry
(``T_odom_base``, ``T_odom_sensor``, ``T_odom_camera``) are the drifting odometry estimate, as a real
driver would attach them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.geometry import R_BODY_OPTICAL, rot_y, rot_z, translation
from common.messages import Image, Odometry, PointCloud, StereoPair
from services.sim.camera import CameraFrame, CameraModel, render
from services.sim.lidar import Vlp16, lidar_scan
from services.sim.odometry import Drift
from services.sim.photometric import Look, draw_exposure, draw_look
from services.sim.route import Vehicle
from services.sim.settings import MOUNT_YAW_DEG, CameraParams, SimParams
from services.sim.world import World, make_world

F64 = NDArray[np.float64]
#: Stream ids in the noise seeds.
_LIDAR, _CAMERA, _RIGHT, _EXPOSURE, _LOOK, _DEPTH = 1, 10, 20, 30, 11, 40


@dataclass(frozen=True)
class Capture:
    """One capture instant: simulation time [s since start] and its wall-clock stamp [ns]."""

    t_s: float
    stamp_ns: int

    @property
    def t_ns(self) -> int:
        return int(round(self.t_s * 1e9))


def lidar_mount(height_m: float = 0.8) -> F64:
    """T_base_lidar: level, ``height_m`` above the base."""
    return translation(0.0, 0.0, height_m)


def camera_mount(name: str, p: CameraParams | None = None) -> F64:
    """T_base_camera of a camera's (left) optical frame: ``mount_offset_m`` from the base's z axis in the
    direction it looks (yaw per :data:`MOUNT_YAW_DEG`), ``mount_height_m`` up, pitched down."""
    p = p if p is not None else CameraParams()
    yaw = math.radians(MOUNT_YAW_DEG[name])
    T: F64 = (translation(p.mount_offset_m * math.cos(yaw), p.mount_offset_m * math.sin(yaw), p.mount_height_m)
              @ rot_z(yaw) @ rot_y(math.radians(p.pitch_down_deg)) @ R_BODY_OPTICAL)
    return T


def camera_model(p: CameraParams) -> CameraModel:
    return CameraModel(p.width_px, p.height_px, p.focal_px, p.baseline_m, p.disparity_sigma_px, p.min_depth_m,
                       p.max_depth_m, p.texture_levels, p.pixel_noise_levels)


class Rig:
    """The vehicle, its sensors and the world they see: ``world``, or else the course, seed and resolution
    of ``params`` (:func:`~services.sim.world.make_world`); the vehicle drives that world's lap."""

    def __init__(self, params: SimParams, world: World | None = None) -> None:
        self.params = params
        self.world = world if world is not None else make_world(params.course, params.seed, params.world_resolution_m)
        self.scene = self.world.scene()
        terrain = self.world.terrain
        self.vehicle = Vehicle(terrain.ride_m, terrain.geometry, params.speed_mps, params.start_s_m, self.world.lap)
        o = params.odom
        self.drift = Drift(self.vehicle.lap.planar, params.seed, o.drift_xy_m_per_sqrt_m,
                           math.radians(o.drift_yaw_deg_per_sqrt_m), o.step_m)
        lp = params.lidar
        self.lidar = Vlp16(lp.n_beams, lp.min_elevation_deg, lp.max_elevation_deg, lp.azimuth_step_deg,
                           lp.max_range_m, lp.range_sigma_m)
        self.T_base_lidar = lidar_mount(params.lidar_height_m)
        self.camera = camera_model(params.camera)
        self.cameras: list[str] = list(params.camera.names)
        self.T_base_camera: dict[str, F64] = {n: camera_mount(n, params.camera) for n in self.cameras}
        #: the run's appearance (photometric style): materials, textures, sun and sky, from the seed
        self.look: Look | None = (draw_look(np.random.default_rng([params.seed, _LOOK]))
                                  if params.camera.style == "photometric" else None)
        phase = np.random.default_rng([params.seed, 3]).uniform(0.0, 2 * math.pi, 2)
        self._light_phase = (float(phase[0]), float(phase[1]))

    def _rng(self, stream: int, c: Capture) -> np.random.Generator:
        return np.random.default_rng([self.params.seed, stream, c.t_ns])

    def true_base(self, t_s: float) -> F64:
        """True T_odom_base (4, 4) at ``t_s`` [s] (the course frame)."""
        return self.vehicle.pose_at(t_s)

    def odom_base(self, t_s: float) -> F64:
        """The odometry estimate of T_odom_base (4, 4) at ``t_s`` [s] (true pose with drift)."""
        s = self.vehicle.start_s_m + self.vehicle.distance(t_s)
        T: F64 = self.drift.correction(s) @ self.true_base(t_s)
        return T

    def brightness(self, t_s: float) -> float:
        """Global lighting factor at ``t_s`` [s]: 1 +- ``brightness_amplitude``, two slow waves."""
        p = self.params.camera
        w = 2 * math.pi * t_s / p.brightness_period_s
        a, b = self._light_phase
        return 1.0 + p.brightness_amplitude * (0.7 * math.sin(w + a) + 0.3 * math.sin(3.7 * w + b))

    def odometry(self, c: Capture) -> Odometry:
        s = self.vehicle.start_s_m + self.vehicle.distance(c.t_s)
        return Odometry(stamp_ns=c.stamp_ns, frame_id="odom", T_odom_base=self.odom_base(c.t_s),
                        cov=self.drift.covariance(s), twist=self.vehicle.twist_at(c.t_s))

    def cloud(self, c: Capture) -> PointCloud:
        self.scene.set_time(c.t_s)
        scan = lidar_scan(self.scene, self.true_base(c.t_s) @ self.T_base_lidar, self.lidar, self._rng(_LIDAR, c))
        name = self.params.lidar.name
        s = self.vehicle.start_s_m + self.vehicle.distance(c.t_s)
        return PointCloud(stamp_ns=c.stamp_ns, frame_id=f"lidar_{name}", sensor=name, kind="lidar",
                          points=scan.points, intensity=scan.intensity,
                          T_odom_sensor=self.odom_base(c.t_s) @ self.T_base_lidar, pose_cov=self.drift.covariance(s))

    def frame(self, camera: str, c: Capture, right: bool = False, with_depth: bool = True) -> CameraFrame:
        """Render camera ``camera`` (its right eye when ``right``) at ``c``, from the true pose."""
        self.scene.set_time(c.t_s)
        T = self.true_base(c.t_s) @ self.T_base_camera[camera]
        index = self.cameras.index(camera)
        stream = (_RIGHT if right else _CAMERA) + index
        if right:
            T = T @ translation(self.params.camera.baseline_m, 0.0, 0.0)
        # both eyes of a pair share the frame's exposure; each has its own sensor noise
        exposure = (draw_exposure(self._rng(_EXPOSURE + index, c), self.params.speed_mps)
                    if self.look is not None else None)
        return render(self.scene, T, self.camera, self._rng(stream, c), self.brightness(c.t_s), with_depth,
                      self.look, exposure, self._rng(_DEPTH + 10 * right + index, c))

    def image(self, camera: str, c: Capture) -> Image:
        f = self.frame(camera, c)
        return Image(stamp_ns=c.stamp_ns, frame_id=f"camera_{camera}", camera=camera, rgb=f.rgb, K=self.camera.K,
                     dist=np.zeros(5), T_odom_camera=self.odom_base(c.t_s) @ self.T_base_camera[camera],
                     depth=f.depth)

    def stereo(self, camera: str, c: Capture, left_rgb: NDArray[np.uint8] | None = None) -> StereoPair:
        """The rectified pair of ``camera``: its (left) image (``left_rgb`` when already rendered for ``c``)
        and one rendered a baseline to its right, along the optical x axis."""
        left = left_rgb if left_rgb is not None else self.frame(camera, c, with_depth=False).rgb
        right = self.frame(camera, c, right=True, with_depth=False)
        return StereoPair(stamp_ns=c.stamp_ns, frame_id=f"camera_{camera}", camera=camera, left=left,
                          right=right.rgb, K=self.camera.K, baseline_m=self.params.camera.baseline_m,
                          T_odom_camera=self.odom_base(c.t_s) @ self.T_base_camera[camera])
