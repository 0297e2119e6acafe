"""The vehicle's route and its true pose: a lap of the course at constant speed, riding on the terrain.

The lap (:class:`Lap`) is the rounded rectangle of :data:`services.sim.course.ROUTE_RECT`, driven
counter-clockwise from the start of the south lane: +x along the south lane, +y up the east leg, -x back
along the north lane (meeting the ramp edge and the stair step head-on), -y down the west leg. The base
frame rides on the terrain (:class:`Vehicle`): its height is the ride surface (the ground averaged over
the vehicle's footprint) and its z axis the normal of that surface, so it pitches on slopes and edges.
Another course passes its own pieces (:func:`rounded_rect_pieces`, :mod:`services.sim.courses.blocks`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.errors import ConfigError
from common.geometry import GridGeometry
from services.sim import course as C

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Piece:
    """A straight (``radius`` 0) or a left-turning arc of the lap, starting at ``s0`` [m] from ``start``
    (x, y) [m] with ``heading`` [rad], ``length`` [m] long."""

    s0: float
    length: float
    start: tuple[float, float]
    heading: float
    radius: float = 0.0


def rounded_rect_pieces(rect: tuple[float, float, float, float], r: float) -> tuple[Piece, ...]:
    """The pieces of a counter-clockwise lap round ``rect`` (x0, y0, x1, y1) [m] with corners of radius
    ``r`` [m], starting where the south side's straight begins, facing +x."""
    x0, y0, x1, y1 = rect
    straights = ((x0 + r, y0, 0.0, x1 - x0 - 2 * r), (x1, y0 + r, math.pi / 2, y1 - y0 - 2 * r),
                 (x1 - r, y1, math.pi, x1 - x0 - 2 * r), (x0, y1 - r, -math.pi / 2, y1 - y0 - 2 * r))
    out: list[Piece] = []
    s = 0.0
    for sx, sy, heading, length in straights:
        out.append(Piece(s, length, (sx, sy), heading))
        s += length
        ex, ey = sx + length * math.cos(heading), sy + length * math.sin(heading)
        out.append(Piece(s, math.pi / 2 * r, (ex, ey), heading, r))
        s += math.pi / 2 * r
    return tuple(out)


class Lap:
    """The closed route, parametrised by the distance driven ``s`` [m] (wrapping every :attr:`length_m`):
    ``pieces`` end to end, by default the first course's lap round :data:`services.sim.course.ROUTE_RECT`."""

    def __init__(self, pieces: Sequence[Piece] | None = None) -> None:
        self.pieces = (tuple(pieces) if pieces is not None
                       else rounded_rect_pieces(C.ROUTE_RECT, C.ROUTE_CORNER_RADIUS_M))
        last = self.pieces[-1]
        self.length_m = last.s0 + last.length

    def _piece(self, s: float) -> tuple[Piece, float]:
        s = s % self.length_m
        for p in self.pieces:
            if s < p.s0 + p.length:
                return p, s - p.s0
        return self.pieces[-1], self.pieces[-1].length

    def planar(self, s: float) -> tuple[float, float, float]:
        """(x, y, yaw) [m, m, rad] of the centre line after driving ``s`` [m]."""
        p, a = self._piece(s)
        c, sn = math.cos(p.heading), math.sin(p.heading)
        if p.radius == 0.0:
            return p.start[0] + a * c, p.start[1] + a * sn, p.heading
        phi = a / p.radius
        # centre of the left turn lies a radius to the left of the start
        cx, cy = p.start[0] - p.radius * sn, p.start[1] + p.radius * c
        yaw = p.heading + phi
        return cx + p.radius * math.sin(yaw), cy - p.radius * math.cos(yaw), yaw

    def curvature(self, s: float) -> float:
        """Signed curvature [1/m] at ``s`` (left turns positive)."""
        p, _ = self._piece(s)
        return 0.0 if p.radius == 0.0 else 1.0 / p.radius


def bilinear(grid: NDArray[np.float32], geom: GridGeometry, x: float, y: float) -> float:
    """Bilinear interpolation of a cell-centred grid at ``(x, y)`` [m], clamped at the border."""
    fx = min(max((x - geom.origin_xy_m[0]) / geom.resolution_m, 0.0), geom.shape[0] - 1.000001)
    fy = min(max((y - geom.origin_xy_m[1]) / geom.resolution_m, 0.0), geom.shape[1] - 1.000001)
    i, j = int(fx), int(fy)
    a, b = fx - i, fy - j
    q = grid[i:i + 2, j:j + 2].astype(np.float64)
    return float((1 - a) * ((1 - b) * q[0, 0] + b * q[0, 1]) + a * ((1 - b) * q[1, 0] + b * q[1, 1]))


def ride_pose(ride: NDArray[np.float32], geom: GridGeometry, x: float, y: float, yaw: float,
              half_footprint_m: float = 0.25) -> F64:
    """T_odom_base (4, 4) standing at planar ``(x, y, yaw)`` on the ride surface: z from the surface,
    z axis along its normal (gradient over +-``half_footprint_m``), x axis the heading tilted into it."""
    h = half_footprint_m
    gx = (bilinear(ride, geom, x + h, y) - bilinear(ride, geom, x - h, y)) / (2 * h)
    gy = (bilinear(ride, geom, x, y + h) - bilinear(ride, geom, x, y - h)) / (2 * h)
    z_axis = np.array([-gx, -gy, 1.0])
    z_axis /= np.linalg.norm(z_axis)
    heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    x_axis = heading - z_axis * (heading @ z_axis)
    x_axis /= np.linalg.norm(x_axis)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x_axis, np.cross(z_axis, x_axis), z_axis
    T[:3, 3] = (x, y, bilinear(ride, geom, x, y))
    return T


class Vehicle:
    """The vehicle driving ``lap`` (default: the first course's) at ``speed_mps`` from ``start_s_m`` along
    it, on the ride surface."""

    def __init__(self, ride: NDArray[np.float32], geom: GridGeometry, speed_mps: float = 0.5,
                 start_s_m: float = 0.0, lap: Lap | None = None) -> None:
        if speed_mps < 0:
            raise ConfigError(f"speed must be >= 0, got {speed_mps}")
        self.lap = lap if lap is not None else Lap()
        self.ride, self.geom = ride, geom
        self.speed_mps = speed_mps
        self.start_s_m = start_s_m

    def distance(self, t: float) -> float:
        """Distance driven [m] at ``t`` [s]."""
        return self.speed_mps * t

    def planar(self, t: float) -> tuple[float, float, float]:
        return self.lap.planar(self.start_s_m + self.distance(t))

    def pose_at(self, t: float) -> F64:
        """True T_odom_base (4, 4) at ``t`` [s]."""
        return ride_pose(self.ride, self.geom, *self.planar(t))

    def twist_at(self, t: float) -> F64:
        """(vx, vy, vz, wx, wy, wz) in the base frame [m/s, rad/s] (planar: speed and yaw rate)."""
        w = self.speed_mps * self.lap.curvature(self.start_s_m + self.distance(t))
        return np.array([self.speed_mps, 0.0, 0.0, 0.0, 0.0, w])
