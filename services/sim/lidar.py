"""The simulated VLP-16: 16 beams, one full turn per scan, Gaussian range noise, ray-cast on the scene."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.classes import by_class
from services.sim.raycast import F64, cast, radii, rotate
from services.sim.world import Scene

#: Profile radii of the horizon search [m]: 2 cm steps to 2 m, then 1 % of the range, to 24 m (the course
#: diagonal is 23.3 m); beyond, the ground is the plane z = 0.
RADII = radii(0.1, 24.0, 0.02, 0.01)
#: Return strength per class [0-255], a rough reflectivity.
REFLECTIVITY: Final[dict[str, float]] = {
    "sky": 0.0,
    "vegetation": 40.0,
    "objects": 120.0,
    "person": 60.0,
    "pavement": 90.0,
    "vehicle": 150.0,
    "mud": 15.0,
    "house": 100.0,
    "asphalt_road": 25.0,
    "smooth_road": 70.0,
    "rough_road": 45.0,
    "very_rough_road": 55.0,
    "low_grass": 35.0,
}
_REFLECTIVITY = by_class(REFLECTIVITY)


@dataclass(frozen=True)
class Vlp16:
    """A VLP-16-like LiDAR: ``n_beams`` evenly spaced in elevation, firings every ``azimuth_step_deg``."""

    n_beams: int = 16
    min_elevation_deg: float = -15.0
    max_elevation_deg: float = 15.0
    azimuth_step_deg: float = 0.2
    max_range_m: float = 100.0
    range_sigma_m: float = 0.03

    @cached_property
    def n_azimuth(self) -> int:
        return int(round(360.0 / self.azimuth_step_deg))

    @cached_property
    def directions(self) -> F64:
        """(n_azimuth * n_beams, 3) unit rays in the sensor frame, azimuth-major (one firing = all beams,
        lowest beam first), the first firing along +x."""
        el = np.radians(np.linspace(self.min_elevation_deg, self.max_elevation_deg, self.n_beams))
        az = np.arange(self.n_azimuth) * math.radians(360.0 / self.n_azimuth)
        a, e = np.meshgrid(az, el, indexing="ij")
        d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
        d.flags.writeable = False
        return d


class Scan(NamedTuple):
    """One scan: ``points`` (M, 3) float32 [m] in the sensor frame (hits only), ``intensity`` (M,) float32
    [0-255], ``ring`` (M,) uint8 beam index (0 = lowest)."""

    points: NDArray[np.float32]
    intensity: NDArray[np.float32]
    ring: NDArray[np.uint8]


def lidar_scan(scene: Scene, T_odom_sensor: F64, lidar: Vlp16, rng: np.random.Generator) -> Scan:
    """Cast one full turn from the true sensor pose ``T_odom_sensor`` (4, 4) into the scene."""
    T = np.asarray(T_odom_sensor, np.float64)
    rays = lidar.directions
    d = rotate(rays, T[:3, :3])
    yaw = math.atan2(T[1, 0], T[0, 0])
    hits = cast(scene.field, T[:3, 3], d, RADII, math.radians(360.0 / lidar.n_azimuth), lidar.max_range_m, yaw)
    ok = np.flatnonzero(np.isfinite(hits.t))
    r = hits.t[ok] + rng.normal(0.0, lidar.range_sigma_m, len(ok))
    cls = scene.field.classes.ravel()[hits.cell[ok]]
    intensity = _REFLECTIVITY[cls] * rng.uniform(0.9, 1.1, len(ok)).astype(np.float32)
    ring = (ok % lidar.n_beams).astype(np.uint8)
    return Scan((rays[ok] * r[:, None]).astype(np.float32), intensity.astype(np.float32), ring)
