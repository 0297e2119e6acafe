"""A synthetic world of analytic primitives and the sensors that look at it. Pure numpy, no I/O.

The world is the ground plane ``z = 0`` plus axis-aligned boxes and ramps (wedges), each carrying a
terrain class. Rays are intersected exactly with every primitive, vectorised over rays; the LiDAR
(VLP-16-like) and the camera (ZED-2-like RGB + depth) are built on :func:`raycast`. Frames follow
REP-103: ``odom`` x forward, y left, z up; the camera's optical frame is z forward, x right, y down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.classes import UNKNOWN, TerrainClass, palette
from common.errors import ConfigError, InvalidInput
from common.geometry import R_BODY_OPTICAL, rot_y, rot_z, translation

F64 = NDArray[np.float64]
#: Hits closer than this along a ray [m] are ignored (a ray starting on a surface does not hit it).
T_EPS = 1e-9
#: Tolerance on face bounds [m], so rays through an edge are not lost to rounding.
BOUND_TOL = 1e-9


@dataclass(frozen=True)
class Box:
    """An axis-aligned box from ``lo`` to ``hi`` (x, y, z) [m] in ``odom``."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    cls: TerrainClass = TerrainClass.OBJECTS

    def __post_init__(self) -> None:
        if not all(a < b for a, b in zip(self.lo, self.hi, strict=True)):
            raise ConfigError(f"box needs lo < hi on every axis, got lo={self.lo} hi={self.hi}")


@dataclass(frozen=True)
class Ramp:
    """A wedge on the ground over [x0, x1] x [y0, y1] [m]: its top rises linearly from 0 at ``x0`` to
    ``height_m`` at ``x1`` (along +x), where a vertical back face drops to the ground."""

    x0: float
    x1: float
    y0: float
    y1: float
    height_m: float
    cls: TerrainClass = TerrainClass.ROUGH_ROAD

    def __post_init__(self) -> None:
        if not (self.x0 < self.x1 and self.y0 < self.y1 and self.height_m > 0):
            raise ConfigError(f"ramp needs x0 < x1, y0 < y1, height > 0, got {self}")

    @property
    def slope(self) -> float:
        """Rise per metre along +x [m/m]."""
        return self.height_m / (self.x1 - self.x0)


@dataclass(frozen=True)
class World:
    """The ground plane z = 0 (class ``ground_cls``) plus boxes and ramps standing on it."""

    boxes: tuple[Box, ...] = ()
    ramps: tuple[Ramp, ...] = ()
    ground_cls: TerrainClass = TerrainClass.ASPHALT_ROAD


def default_world() -> World:
    """Flat asphalt with a 1 x 1 x 0.5 m object box at (3, 1.5), a 0.3 m rough-road ramp over
    x 2..4, y -2.5..-1, and a 0.6 x 0.6 x 0.4 m vegetation box (a bush) at (-2.5, 1)."""
    return World(
        boxes=(Box((2.5, 1.0, 0.0), (3.5, 2.0, 0.5), TerrainClass.OBJECTS),
               Box((-2.8, 0.7, 0.0), (-2.2, 1.3, 0.4), TerrainClass.VEGETATION)),
        ramps=(Ramp(2.0, 4.0, -2.5, -1.0, 0.3, TerrainClass.ROUGH_ROAD),),
    )


# --- the surface seen from above ----------------------------------------------------------------

def _inside_xy(x: F64, y: F64, x0: float, x1: float, y0: float, y1: float) -> NDArray[np.bool_]:
    return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)


def _top_surface(world: World, x: F64, y: F64) -> tuple[F64, NDArray[np.uint8]]:
    # A primitive owns a point only where it rises above what is there (the ramp's zero-height foot
    # stays ground), which is what a ray from above sees.
    z = np.zeros(np.broadcast(x, y).shape)
    cls = np.full(z.shape, int(world.ground_cls), np.uint8)
    for b in world.boxes:
        cover = _inside_xy(x, y, b.lo[0], b.hi[0], b.lo[1], b.hi[1]) & (b.hi[2] > z)
        z = np.where(cover, b.hi[2], z)
        cls = np.where(cover, np.uint8(b.cls), cls)
    for r in world.ramps:
        top = r.slope * (x - r.x0)
        cover = _inside_xy(x, y, r.x0, r.x1, r.y0, r.y1) & (top > z)
        z = np.where(cover, top, z)
        cls = np.where(cover, np.uint8(r.cls), cls)
    return z, cls


def height_at(world: World, x: NDArray[np.floating] | float, y: NDArray[np.floating] | float) -> F64:
    """Height [m] of the top surface at ``(x, y)`` [m, odom] (broadcast); the ground is 0."""
    return _top_surface(world, np.asarray(x, np.float64), np.asarray(y, np.float64))[0]


def class_at(world: World, x: NDArray[np.floating] | float,
             y: NDArray[np.floating] | float) -> NDArray[np.uint8]:
    """Terrain class id of the top surface at ``(x, y)`` [m, odom] (broadcast)."""
    return _top_surface(world, np.asarray(x, np.float64), np.asarray(y, np.float64))[1]


# --- ray casting ---------------------------------------------------------------------------------

def _plane_t(num: F64, den: F64) -> F64:
    """``num / den`` where that is a forward hit (> T_EPS), else +inf."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    return np.where((den != 0) & (t > T_EPS), t, np.inf)


def _point(o: F64, d: F64, t: F64) -> F64:
    """Points ``o + t d`` (N, 3); rays that miss (t = inf) give their origin, to be masked out."""
    return o + np.where(np.isfinite(t), t, 0.0)[:, None] * d


def _within(v: F64, lo: float | F64, hi: float | F64) -> NDArray[np.bool_]:
    return (v >= lo - BOUND_TOL) & (v <= hi + BOUND_TOL)


def _box_t(o: F64, d: F64, b: Box) -> F64:
    """Entry distance of rays into a box by the slab method; +inf for a miss (or an origin inside)."""
    lo, hi = np.asarray(b.lo), np.asarray(b.hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    parallel = d == 0
    inside = (o >= lo) & (o <= hi)
    t_min = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    t_max = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    t_near, t_far = t_min.max(axis=1), t_max.min(axis=1)
    return np.where((t_near <= t_far) & (t_near > T_EPS), t_near, np.inf)


def _ramp_t(o: F64, d: F64, r: Ramp) -> F64:
    """Nearest hit with a ramp's top, back and two triangular side faces; +inf for a miss."""
    s = r.slope
    t_top = _plane_t(s * (o[:, 0] - r.x0) - o[:, 2], d[:, 2] - s * d[:, 0])
    p = _point(o, d, t_top)
    t_top = np.where(_within(p[:, 0], r.x0, r.x1) & _within(p[:, 1], r.y0, r.y1), t_top, np.inf)

    t_back = _plane_t(r.x1 - o[:, 0], d[:, 0])
    p = _point(o, d, t_back)
    t_back = np.where(_within(p[:, 1], r.y0, r.y1) & _within(p[:, 2], 0.0, r.height_m), t_back, np.inf)

    t = np.minimum(t_top, t_back)
    for y_side in (r.y0, r.y1):
        t_side = _plane_t(y_side - o[:, 1], d[:, 1])
        p = _point(o, d, t_side)
        ok = _within(p[:, 0], r.x0, r.x1) & _within(p[:, 2], 0.0, s * (p[:, 0] - r.x0))
        t = np.minimum(t, np.where(ok, t_side, np.inf))
    return t


# (N, 3) x (3, 3) products go through einsum's own loops, not BLAS: on a busy 2-core host the OpenBLAS
# thread pool made a camera frame 3-5 times slower than single-threaded code.
def _dot(a: F64, b: F64) -> F64:
    """Row-wise dot product of (N, 3) and/or (3,) vectors."""
    out: F64 = np.einsum("...i,...i->...", a, b)
    return out


def _rotate(v: F64, R: F64) -> F64:
    """``v @ R.T`` for (N, 3) vectors and a (3, 3) rotation."""
    out: F64 = np.einsum("ij,kj->ik", v, R)
    return out


def _bounding_sphere(prim: Box | Ramp) -> tuple[F64, float]:
    """Centre (3,) [m] and radius [m] of a sphere enclosing a primitive."""
    if isinstance(prim, Box):
        lo, hi = np.asarray(prim.lo), np.asarray(prim.hi)
    else:
        lo, hi = np.array([prim.x0, prim.y0, 0.0]), np.array([prim.x1, prim.y1, prim.height_m])
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2


def _candidates(o: F64, d: F64, prim: Box | Ramp, t_best: F64) -> NDArray[np.intp]:
    """Indices of rays that pass through the primitive's bounding sphere before their best hit so far."""
    c, radius = _bounding_sphere(prim)
    w = c - o
    proj = _dot(d, w)
    dist2 = _dot(w, w) - proj**2
    return np.flatnonzero((dist2 <= radius**2) & (proj > -radius) & (proj - radius < t_best))


def raycast(world: World, origins: NDArray[np.floating], directions: NDArray[np.floating],
            max_range_m: float) -> tuple[F64, NDArray[np.uint8]]:
    """Exact first hits of rays with the world.

    Each primitive is tested only on the rays that cross its bounding sphere, so the cost is about
    one plane test per ray plus the rays that look at objects.

    :param origins: (N, 3) or (3,) ray origins [m, odom].
    :param directions: (N, 3) unit directions in ``odom`` (the range is along them, so unit matters).
    :param max_range_m: hits farther than this [m] count as misses.
    :raises InvalidInput: when the origins' shape fits neither form.
    :returns: ``(t, cls)``: (N,) float64 range [m] (NaN = no hit) and (N,) uint8 class id (255 = no hit).
    """
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    o = np.asarray(origins, np.float64)
    if o.shape not in ((3,), d.shape):
        raise InvalidInput("origins", f"shape {o.shape}, expected (3,) or {d.shape}", "shape")
    t = _plane_t(-(o[..., 2] + np.zeros(len(d))), d[:, 2])
    cls = np.full(len(d), int(world.ground_cls), np.uint8)
    prims: tuple[Box | Ramp, ...] = (*world.boxes, *world.ramps)
    for prim in prims:
        idx = _candidates(o, d, prim, t)
        o_sub = np.broadcast_to(o, d.shape)[idx]
        t_hit = _box_t(o_sub, d[idx], prim) if isinstance(prim, Box) else _ramp_t(o_sub, d[idx], prim)
        closer = t_hit < t[idx]
        t[idx[closer]] = t_hit[closer]
        cls[idx[closer]] = np.uint8(prim.cls)
    hit = t <= max_range_m
    return np.where(hit, t, np.nan), np.where(hit, cls, np.uint8(UNKNOWN))


# --- LiDAR ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Vlp16:
    """A VLP-16-like spinning LiDAR: ``n_beams`` evenly spaced in elevation, one full turn per scan."""

    n_beams: int = 16
    min_elevation_deg: float = -15.0
    max_elevation_deg: float = 15.0
    azimuth_step_deg: float = 0.4
    max_range_m: float = 100.0
    range_sigma_m: float = 0.03

    def directions(self) -> F64:
        """(n_azimuth * n_beams, 3) unit rays in the sensor frame, azimuth-major (one firing = all beams)."""
        el = np.radians(np.linspace(self.min_elevation_deg, self.max_elevation_deg, self.n_beams))
        az = np.radians(np.arange(0.0, 360.0, self.azimuth_step_deg))
        a, e = np.meshgrid(az, el, indexing="ij")
        return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)


def lidar_scan(world: World, T_odom_sensor: F64, params: Vlp16,
               rng: np.random.Generator) -> NDArray[np.float32]:
    """One full scan: (M, 3) float32 points [m] in the sensor frame, hits only, Gaussian range noise."""
    T = np.asarray(T_odom_sensor, np.float64)
    rays = params.directions()
    t, _ = raycast(world, T[:3, 3], _rotate(rays, T[:3, :3]), params.max_range_m)
    hit = np.isfinite(t)
    r = t[hit] + rng.normal(0.0, params.range_sigma_m, int(hit.sum()))
    return (rays[hit] * r[:, None]).astype(np.float32)


# --- camera --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StereoDepth:
    """Stereo depth model (ZED-2 defaults): ``sigma_z = z^2 * disparity_sigma_px / (f * baseline)``."""

    baseline_m: float = 0.12
    disparity_sigma_px: float = 0.15
    min_depth_m: float = 0.3
    max_depth_m: float = 10.0


class CameraFrame(NamedTuple):
    """One rendered frame: rgb (H, W, 3) uint8, depth (H, W) float32 [m] along optical z (NaN = none),
    class_ids (H, W) uint8 (sky where no surface was hit)."""

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    class_ids: NDArray[np.uint8]


def camera_rays(K: F64, hw: tuple[int, int]) -> F64:
    """(H, W, 3) rays in the optical frame through pixel centres (integer u, v), scaled to z = 1."""
    h, w = hw
    k_inv = np.linalg.inv(np.asarray(K, np.float64))
    u = np.arange(w, dtype=np.float64)[None, :, None]
    v = np.arange(h, dtype=np.float64)[:, None, None]
    return u * k_inv[:, 0] + v * k_inv[:, 1] + k_inv[:, 2]


def render_camera(world: World, T_odom_camera: F64, K: F64, hw: tuple[int, int], rng: np.random.Generator,
                  depth_model: StereoDepth = StereoDepth(), texture: int = 12,
                  max_range_m: float = 200.0) -> CameraFrame:
    """Render a pinhole camera (zero distortion) whose optical frame is at ``T_odom_camera``.

    RGB is the class colour plus a uniform per-pixel intensity offset in [-texture, texture]; depth gets
    stereo noise and is NaN where the measured depth lies outside [min_depth_m, max_depth_m].
    """
    T = np.asarray(T_odom_camera, np.float64)
    rays = camera_rays(K, hw).reshape(-1, 3)
    norm = np.sqrt(_dot(rays, rays))
    t, cls = raycast(world, T[:3, 3], _rotate(rays / norm[:, None], T[:3, :3]), max_range_m)
    z = (t / norm).reshape(hw)
    cls_img = np.where(np.isfinite(z), cls.reshape(hw), np.uint8(TerrainClass.SKY))

    offset = rng.integers(-texture, texture + 1, size=hw, dtype=np.int16)
    rgb = np.clip(palette()[cls_img].astype(np.int16) + offset[..., None], 0, 255).astype(np.uint8)

    f = float(K[0][0])
    sigma = z**2 * depth_model.disparity_sigma_px / (f * depth_model.baseline_m)
    noisy = z + sigma * rng.standard_normal(hw)
    keep = (noisy >= depth_model.min_depth_m) & (noisy <= depth_model.max_depth_m)  # NaN -> False
    depth = np.where(keep, noisy, np.nan).astype(np.float32)
    return CameraFrame(rgb, depth, cls_img.astype(np.uint8))


# --- robot: trajectory and sensor mounts ---------------------------------------------------------

@dataclass(frozen=True)
class Trajectory:
    """Constant-speed counter-clockwise circle; the base faces along the path (yaw = angle + 90 deg).

    At ``t = 0`` with the default phase the robot is at (0, -radius) facing +x, so it starts looking
    at the ramp and the box of :func:`default_world`.
    """

    radius_m: float = 1.5
    speed_mps: float = 0.3
    center_xy_m: tuple[float, float] = (0.0, 0.0)
    phase_rad: float = -math.pi / 2

    def __post_init__(self) -> None:
        if not (self.radius_m > 0 and self.speed_mps >= 0):
            raise ConfigError(f"trajectory needs radius > 0 and speed >= 0, got {self}")

    def pose_at(self, t_s: float) -> F64:
        """T_odom_base (4, 4) at time ``t_s`` [s] since the start."""
        a = self.phase_rad + self.speed_mps / self.radius_m * t_s
        x = self.center_xy_m[0] + self.radius_m * math.cos(a)
        y = self.center_xy_m[1] + self.radius_m * math.sin(a)
        T: F64 = translation(x, y, 0.0) @ rot_z(a + math.pi / 2)
        return T

    def twist(self) -> F64:
        """(vx, vy, vz, wx, wy, wz) in the base frame [m/s, rad/s] (constant along the circle)."""
        return np.array([self.speed_mps, 0.0, 0.0, 0.0, 0.0, self.speed_mps / self.radius_m])


def lidar_mount() -> F64:
    """T_base_lidar: level, 0.8 m above the base."""
    return translation(0.0, 0.0, 0.8)


def camera_mount(pitch_down_deg: float = 20.0) -> F64:
    """T_base_camera of the front camera's optical frame: at (0.2, 0, 0.6) m, pitched down."""
    T: F64 = translation(0.2, 0.0, 0.6) @ rot_y(math.radians(pitch_down_deg)) @ R_BODY_OPTICAL
    return T


def camera_intrinsics(width: int = 320, height: int = 240) -> F64:
    """K (3, 3) of the front camera: fx = fy = 200 px at 320 px wide (scaled with width), centred."""
    f = 200.0 * width / 320.0
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
