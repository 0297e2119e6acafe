"""The simulated ZED-2-like camera: RGB with per-class texture and lighting, depth with stereo noise.

Colour: the class colour of :data:`common.classes.COLORS_RGB` plus a grey offset from the world-fixed
albedo of the cell hit (so textures stay put as the camera moves and stereo matching can work), scaled
per class to at most ``texture_levels``, times a global ``brightness`` (lighting), plus per-pixel sensor
noise of at most ``pixel_noise_levels``. With the defaults a pixel stays within about +-20 levels of
its class colour, which keeps a nearest-colour classifier exact (docs/simulator.md).
Depth: Z along the optical axis [m] with the stereo noise ``sigma_z = z^2 * sigma_d / (f * B)``, NaN where
the noisy depth lies outside ``[min_depth_m, max_depth_m]`` and on the sky.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.classes import COLORS_RGB, TerrainClass, by_class
from services.sim.lidar import RADII
from services.sim.photometric import Exposure, Look, draw_exposure, finish, shade
from services.sim.raycast import F64, cast, rotate
from services.sim.world import Scene

#: Texture amplitude per class, as a share of ``texture_levels``.
TEXTURE_SHARE: Final[dict[str, float]] = {
    "sky": 0.0,
    "vegetation": 1.0,
    "objects": 0.5,
    "person": 0.6,
    "pavement": 0.7,
    "vehicle": 0.4,
    "mud": 0.8,
    "house": 0.6,
    "asphalt_road": 0.7,
    "smooth_road": 0.5,
    "rough_road": 0.9,
    "very_rough_road": 1.0,
    "low_grass": 1.0,
}
_TEXTURE_SHARE = by_class(TEXTURE_SHARE)
_COLORS = np.asarray(COLORS_RGB, np.float32)
#: Bisection steps: brackets end below 2.5 mm within 1 m and 6 mm at 5 m, far below the stereo noise
#: (6 mm at 1 m, 16 cm at 5 m); flat tops are solved exactly anyway.
BISECT_STEPS = 3
#: Albedo index stride per 5 cm of height on vertical faces (so walls are not uniform columns).
_FACE_STRIDE = 7919


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera (square pixels, principal point at the centre, no distortion) and its stereo rig."""

    width_px: int = 320
    height_px: int = 240
    focal_px: float = 200.0
    baseline_m: float = 0.12
    disparity_sigma_px: float = 0.15
    min_depth_m: float = 0.3
    max_depth_m: float = 10.0
    texture_levels: int = 8
    pixel_noise_levels: int = 2

    @cached_property
    def K(self) -> F64:
        """(3, 3) intrinsics [px]."""
        f = self.focal_px
        return np.array([[f, 0.0, self.width_px / 2.0], [0.0, f, self.height_px / 2.0], [0.0, 0.0, 1.0]])

    @cached_property
    def rays(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Unit rays (N, 3) float32 in the optical frame, in search order: columns right to left, each
        bottom to top (so that azimuth bins and elevations both ascend; :func:`to_image` undoes it),
        and each ray's length when scaled to z = 1 (depth = range / length)."""
        h, w = self.height_px, self.width_px
        u, v = np.meshgrid(np.arange(w)[::-1], np.arange(h)[::-1], indexing="ij")
        k_inv = np.linalg.inv(self.K)
        rays = u.ravel()[:, None] * k_inv[:, 0] + v.ravel()[:, None] * k_inv[:, 1] + k_inv[:, 2]
        norm = np.linalg.norm(rays, axis=1)
        return (rays / norm[:, None]).astype(np.float32), norm.astype(np.float32)

    def to_image(self, a: NDArray[np.generic]) -> NDArray[np.generic]:
        """Per-ray values in search order (N, ...) -> image layout (H, W, ...)."""
        h, w = self.height_px, self.width_px
        return np.ascontiguousarray(a.reshape(w, h, *a.shape[1:])[::-1, ::-1].swapaxes(0, 1))

    def sigma_z(self, z: NDArray[np.floating]) -> NDArray[np.floating]:
        """Stereo depth noise [m] at depth ``z`` [m]."""
        out: NDArray[np.floating] = z**2 * self.disparity_sigma_px / (self.focal_px * self.baseline_m)
        return out


class CameraFrame(NamedTuple):
    """One frame: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 [m] (NaN = none), ``class_ids`` (H, W)
    uint8 true class per pixel (sky where nothing is hit)."""

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    class_ids: NDArray[np.uint8]


def _colors(scene: Scene, cls: NDArray[np.uint8], cell: NDArray[np.intp], faces: NDArray[np.intp], face_z: F64,
            model: CameraModel, brightness: float, rng: np.random.Generator) -> NDArray[np.uint8]:
    """(N, 3) colours of the hits: brightness * class colour + scaled albedo + sensor noise.

    The brightness scales the class colour only: on the texture offset (<= 40 levels) it would change
    less than 0.2 levels per percent.
    """
    albedo = scene.albedo.ravel()
    idx = np.maximum(cell, 0)
    # on a vertical face the albedo row also steps with height (5 cm bands)
    idx[faces] = (idx[faces] + (face_z * 20.0).astype(np.intp) * _FACE_STRIDE) % albedo.size
    tex = albedo[idx].astype(np.float32)
    tex *= (_TEXTURE_SHARE * np.float32(model.texture_levels / 127.0))[cls]
    offset = np.rint(tex).astype(np.int16)
    offset[cell < 0] = 0
    if model.pixel_noise_levels:
        n = model.pixel_noise_levels
        offset += rng.integers(-n, n + 1, size=len(cls), dtype=np.int16)
    lut = np.rint(_COLORS * np.float32(brightness)).astype(np.int16)
    val = lut[cls]
    val += offset[:, None]
    np.clip(val, 0, 255, out=val)
    out: NDArray[np.uint8] = val.astype(np.uint8)
    return out


def render(scene: Scene, T_odom_camera: F64, model: CameraModel, rng: np.random.Generator,
           brightness: float = 1.0, with_depth: bool = True, look: Look | None = None,
           exposure: Exposure | None = None, depth_rng: np.random.Generator | None = None) -> CameraFrame:
    """Render the camera whose optical frame has the true pose ``T_odom_camera`` (4, 4).

    With a ``look`` the image is photometric (:mod:`services.sim.photometric`, ``exposure`` drawn from
    ``rng`` when not given; ``brightness`` unused); without, flat class colours plus texture offsets.
    The depth noise comes from ``depth_rng`` (default ``rng``, after the image's draws): with its own
    generator the depth is the same whatever the image style."""
    T = np.asarray(T_odom_camera, np.float64)
    rays, norm = model.rays
    d = rotate(rays, T[:3, :3])
    az_ref = math.atan2(T[1, 2], T[0, 2])
    hits = cast(scene.field, T[:3, 3], d, RADII, 0.5 / model.focal_px, 1e3, az_ref, BISECT_STEPS)
    cls = np.where(hits.cell >= 0, scene.field.classes.ravel()[np.maximum(hits.cell, 0)],
                   np.uint8(TerrainClass.SKY)).astype(np.uint8)
    faces = np.flatnonzero(hits.face)
    face_z = T[2, 3] + hits.t[faces] * d[faces, 2]
    if look is not None:
        exp = exposure if exposure is not None else draw_exposure(rng)
        pos = (T[:3, 3].astype(np.float32) + hits.t[:, None] * d).astype(np.float32)
        ground_z = scene.ground.ravel()[np.maximum(hits.cell, 0)]
        radiance = shade(look, scene.lighting(look), cls, hits.cell, hits.face, pos, d.astype(np.float32),
                         hits.t, model.focal_px, scene.blotches, ground_z, scene.person)
        rgb = finish(model.to_image(radiance), exp, rng)  # type: ignore[arg-type]
    else:
        rgb = model.to_image(_colors(scene, cls, hits.cell, faces, face_z, model, brightness, rng))  # type: ignore[assignment]
    depth = np.full(len(cls), np.nan, np.float32)
    if with_depth:
        z = hits.t / norm
        z += model.sigma_z(z) * (depth_rng or rng).standard_normal(len(z), dtype=np.float32)
        keep = (z >= model.min_depth_m) & (z <= model.max_depth_m)  # NaN -> False
        depth[keep] = z[keep]
    return CameraFrame(rgb, model.to_image(depth), model.to_image(cls))  # type: ignore[arg-type]
