"""Photometric camera rendering: what a real camera would record of the simulated course.

A pixel's colour is computed, not looked up. Per hit of a camera ray:

- **material**: a base colour per class drawn, per run, from distributions that overlap the way real
  terrain does (mud, packed dirt and gravel roads share browns; grass and vegetation share greens;
  asphalt, pavement and house walls share greys), one variant per object, vehicle, house and person
  (clothing by height; a vehicle's windows are dark glass that mirrors the sky), varied in brightness by
  the world-fixed albedo blotches;
- **texture**: the real photographs of ``textures/`` (grass, gravel, brick; CC0; the grass turned a
  quarter for leaves) or fine procedural noise, mapped in world coordinates (ground: x, y; walls: along
  the face and z) at a per-run scale and contrast, filtered by distance (a mip level per pixel
  footprint);
- **light**: Lambert shading by the surface normal (from the smoothed heightfield; faces turned to the
  camera) under a sun of random direction and strength plus a sky ambient, with cast shadows (the
  terrain and the obstacles from a shadow map, the walking person analytically); mud is wet and
  mirrors the sky at grazing angles (Schlick's Fresnel term);
- **sky**: a gradient from horizon to zenith, a sun glow and a cloud layer.

Per frame, then: auto-exposure with a random offset, white-balance gains, motion blur along a random
direction whose length grows with speed, lens vignetting, shot and read noise, and sRGB encoding. The
label colours of Table 1 play no part, so a nearest-colour classifier cannot recover the labels.

Everything is drawn from seeded generators: a :class:`Look` per run (``draw_look``) and an
:class:`Exposure` per frame (``draw_exposure``), so a frame is a pure function of the seeds and the pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Final

import cv2
import numpy as np
from numpy.typing import NDArray

from common.classes import N_CLASSES, TerrainClass

F32 = NDArray[np.float32]
T = TerrainClass
TEXTURE_DIR: Final = Path(__file__).with_name("textures")
#: Texture ids: 0 fine procedural noise, then the photographs, then the grass photograph turned a quarter
#: (leaves and stems across, for bushes and hedges).
NOISE, GRASS, GRAVEL, BRICK, LEAVES = 0, 1, 2, 3, 4
_PHOTOS: Final = ("grass", "gravel", "brick")
MIP_LEVELS: Final = 6
#: Variants per class (objects, vehicles, houses, people differ from one another; one per metre block).
VARIANTS: Final = 4

#: Material families per class, sRGB 0-255: each run draws one colour per class (and per variant) near
#: one of them. The families overlap across classes on purpose.
MATERIALS: Final[dict[TerrainClass, tuple[tuple[int, int, int], ...]]] = {
    T.SKY: ((140, 170, 210),),
    T.VEGETATION: ((52, 82, 38), (70, 95, 45), (95, 100, 50), (120, 100, 55)),
    T.OBJECTS: ((120, 118, 112), (140, 100, 60), (40, 70, 160), (200, 90, 30), (170, 40, 40), (100, 95, 85)),
    T.PERSON: ((40, 45, 60), (130, 45, 40), (70, 90, 60), (160, 150, 130), (60, 60, 60), (180, 160, 60)),
    T.PAVEMENT: ((150, 147, 140), (170, 165, 155), (130, 128, 125), (160, 140, 130)),
    T.VEHICLE: ((180, 180, 185), (40, 40, 45), (130, 30, 30), (50, 70, 110), (200, 190, 160), (90, 100, 70)),
    T.MUD: ((75, 60, 45), (90, 72, 52), (62, 52, 42), (100, 85, 65)),
    T.HOUSE: ((160, 150, 140), (150, 90, 70), (190, 185, 170), (120, 115, 110)),
    T.ASPHALT_ROAD: ((60, 60, 62), (75, 75, 78), (90, 88, 86), (70, 68, 66)),
    T.SMOOTH_ROAD: ((145, 125, 100), (130, 115, 95), (155, 140, 120), (120, 110, 100)),
    T.ROUGH_ROAD: ((120, 105, 85), (110, 100, 88), (135, 120, 100), (100, 90, 80)),
    T.VERY_ROUGH_ROAD: ((105, 95, 85), (125, 115, 105), (95, 85, 75), (115, 100, 80)),
    T.LOW_GRASS: ((85, 120, 50), (105, 125, 60), (130, 130, 70), (70, 105, 45)),
}
#: Per class: texture id, texture tile size range [m], contrast range (share of the albedo), blotch
#: amplitude (share, from the world's coarse albedo).
SURFACE: Final[dict[TerrainClass, tuple[int, tuple[float, float], tuple[float, float], float]]] = {
    T.SKY: (NOISE, (1.0, 1.0), (0.0, 0.0), 0.0),
    T.VEGETATION: (LEAVES, (0.3, 0.8), (0.6, 0.9), 0.25),
    T.OBJECTS: (NOISE, (0.3, 0.8), (0.15, 0.3), 0.1),
    T.PERSON: (NOISE, (0.3, 0.6), (0.05, 0.15), 0.0),
    T.PAVEMENT: (BRICK, (0.6, 1.2), (0.15, 0.35), 0.1),
    T.VEHICLE: (NOISE, (1.0, 2.0), (0.02, 0.06), 0.0),
    T.MUD: (NOISE, (1.0, 3.0), (0.1, 0.2), 0.35),
    T.HOUSE: (BRICK, (1.0, 2.0), (0.2, 0.45), 0.1),
    T.ASPHALT_ROAD: (NOISE, (0.2, 0.5), (0.1, 0.25), 0.15),
    T.SMOOTH_ROAD: (NOISE, (0.6, 1.5), (0.08, 0.18), 0.3),
    T.ROUGH_ROAD: (GRAVEL, (0.8, 1.5), (0.3, 0.45), 0.2),
    T.VERY_ROUGH_ROAD: (GRAVEL, (0.25, 0.5), (0.5, 0.8), 0.2),
    T.LOW_GRASS: (GRASS, (0.8, 2.0), (0.4, 0.7), 0.3),
}
_HAS_VARIANTS: Final = np.isin(np.arange(N_CLASSES), [T.OBJECTS, T.VEHICLE, T.HOUSE, T.PERSON])
#: A face hit where the smoothed surface's normal is steeper than this (n_z below it) is a wall; above it,
#: the face of a small step in rough ground, shaded and textured as ground.
MICRO_FACE_NZ: Final = 0.9
#: Heights above the ground [m] of a vehicle's windows.
WINDOWS_M: Final = (1.0, 1.4)
#: Heights above the ground [m] where a person's trousers end and the shirt ends (head above).
PERSON_BANDS_M: Final = (0.85, 1.5)
SKIN: Final = ((200, 160, 130), (150, 110, 80), (110, 75, 55), (230, 200, 170))
#: Coarse shadow map: this many world cells per shadow cell (2 cm cells -> 8 cm).
SHADOW_COARSEN: Final = 4


def srgb_to_linear(c: NDArray[np.floating]) -> F32:
    x = np.asarray(c, np.float32) / np.float32(255.0)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb8(x: NDArray[np.floating]) -> NDArray[np.uint8]:
    x = np.clip(np.asarray(x, np.float32), 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.asarray(np.rint(y * 255.0), np.uint8)


@dataclass(frozen=True, eq=False)
class Look:
    """One run's appearance: materials, textures, sun and sky (:func:`draw_look`)."""

    albedo: F32  # (13, VARIANTS, 3) linear RGB
    skin: F32  # (VARIANTS, 3) linear RGB
    texture: NDArray[np.int8]  # (13,) texture id
    texture_scale_m: F32  # (13,)
    texture_contrast: F32  # (13,)
    blotch: F32  # (13,)
    sun_dir: F32  # (3,) unit, towards the sun
    sun_rgb: F32  # (3,)
    ambient_rgb: F32  # (3,)
    sky_zenith: F32  # (3,)
    sky_horizon: F32  # (3,)
    cloud_cover: float
    clouds: F32 = field(repr=False)  # (256, 256) in [0, 1]
    wetness: float = 0.8  # share of the sky mud mirrors (times Fresnel)
    sky_gain: float = 1.0  # sky radiance relative to a lit white surface's


    @property
    def sun_elevation_rad(self) -> float:
        return math.asin(float(self.sun_dir[2]))


def draw_look(rng: np.random.Generator) -> Look:
    """A random run appearance: a season (greens towards browns), one colour per class and variant near
    one of its families, texture scale and contrast, sun direction (elevation 20-70 deg) and strength,
    overcast share, sky colours and a cloud layer."""
    season = float(rng.uniform(0.0, 1.0))  # 0: spring greens, 1: late summer, dry
    albedo = np.zeros((N_CLASSES, VARIANTS, 3), np.float32)
    for cls, fams in MATERIALS.items():
        for v in range(VARIANTS):
            base = np.asarray(fams[int(rng.integers(len(fams)))], np.float32)
            if cls in (T.VEGETATION, T.LOW_GRASS):
                base = base + season * np.array([35.0, 5.0, -5.0], np.float32)
            base = (base * rng.uniform(0.85, 1.15) + rng.normal(0.0, 6.0, 3)).astype(np.float32)
            albedo[int(cls), v] = srgb_to_linear(np.clip(base, 5, 250))
    skin = np.stack([srgb_to_linear(np.clip(np.asarray(SKIN[int(rng.integers(len(SKIN)))], np.float32)
                                            + rng.normal(0, 8, 3), 5, 250)) for _ in range(VARIANTS)])
    tex = np.array([SURFACE[T(c)][0] for c in range(N_CLASSES)], np.int8)
    scale = np.array([rng.uniform(*SURFACE[T(c)][1]) for c in range(N_CLASSES)], np.float32)
    contrast = np.array([rng.uniform(*SURFACE[T(c)][2]) for c in range(N_CLASSES)], np.float32)
    blotch = np.array([SURFACE[T(c)][3] for c in range(N_CLASSES)], np.float32)
    elev = math.radians(rng.uniform(20.0, 70.0))
    az = rng.uniform(-math.pi, math.pi)
    sun_dir = np.array([math.cos(elev) * math.cos(az), math.cos(elev) * math.sin(az), math.sin(elev)], np.float32)
    overcast = float(rng.uniform(0.0, 1.0)) ** 2
    warm = float(rng.uniform(-1.0, 1.0))  # sun colour: bluish noon to warm evening
    strength = np.float32(3.0 * (1.0 - 0.85 * overcast))
    sun_rgb = np.array([1.0 + 0.12 * warm, 1.0, 1.0 - 0.15 * warm], np.float32) * strength
    sky_tint = np.array([0.55, 0.7, 1.0], np.float32) * (1 - overcast) + np.float32(0.8) * overcast
    ambient = sky_tint * np.float32(0.55 + 0.5 * overcast)
    zenith = srgb_to_linear(np.clip(np.array([70, 120, 200]) * (1 - overcast) + 175 * overcast
                                    + rng.normal(0, 10, 3), 0, 255))
    horizon = srgb_to_linear(np.clip(np.array([180, 200, 225]) * (1 - overcast) + 200 * overcast
                                     + rng.normal(0, 8, 3), 0, 255))
    clouds = _wrap_blur(rng.random((256, 256)).astype(np.float32), 12.0)
    clouds = (clouds - clouds.min()) / max(float(np.ptp(clouds)), 1e-6)
    return Look(albedo, skin, tex, scale, contrast, blotch, sun_dir, sun_rgb, ambient, zenith, horizon,
                float(rng.uniform(0.0, 1.0)), clouds.astype(np.float32), float(rng.uniform(0.5, 1.0)),
                float(1.5 + 1.5 * (1.0 - overcast)))


@dataclass(frozen=True)
class Exposure:
    """One frame's camera response: exposure offset (stops), white-balance gains, blur, vignette, noise."""

    stops: float
    white_balance: tuple[float, float, float]
    blur_px: float
    blur_angle_rad: float
    vignette: float
    read_noise: float
    shot_noise: float


def draw_exposure(rng: np.random.Generator, speed_mps: float = 0.0) -> Exposure:
    """A frame's exposure: +-0.5 stops about auto-exposure, white balance +-8 %, motion blur of
    ``speed * 3`` px (at 0.5 m/s, 1.5 px) plus shake, vignetting 0.1-0.4, read noise 0.4-1.5 %,
    shot noise."""
    wb = rng.uniform(0.92, 1.08, 3)
    return Exposure(float(rng.normal(0.0, 0.25)), (float(wb[0]), 1.0, float(wb[2])),
                    float(abs(speed_mps) * 3.0 + rng.uniform(0.0, 0.8)), float(rng.uniform(0, math.pi)),
                    float(rng.uniform(0.1, 0.4)), float(rng.uniform(0.004, 0.015)), float(rng.uniform(0.005, 0.02)))


def _wrap_blur(a: F32, sigma: float) -> F32:
    """Gaussian blur of a tile that wraps around (the result tiles seamlessly)."""
    h, w = a.shape
    big = np.asarray(cv2.GaussianBlur(np.tile(a, (3, 3)), (0, 0), sigma), np.float32)
    return np.ascontiguousarray(big[h:2 * h, w:2 * w])


@cache
def textures() -> tuple[tuple[F32, ...], ...]:
    """Per texture id, its mip pyramid (level 0: 512 x 512, each next one blurred and halved),
    zero mean and unit standard deviation at level 0. Id 0 is seeded procedural noise."""
    out: list[tuple[F32, ...]] = []
    noise = _wrap_blur(np.random.default_rng(12345).standard_normal((512, 512)).astype(np.float32), 1.2)
    sources: list[F32] = [noise]
    for name in _PHOTOS:
        img = cv2.imread(str(TEXTURE_DIR / f"{name}.png"), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise FileNotFoundError(f"{TEXTURE_DIR / name}.png: texture missing")
        sources.append(img.astype(np.float32))
    sources.append(np.ascontiguousarray(sources[GRASS].T))
    for src in sources:
        t = (src - src.mean()) / max(float(src.std()), 1e-6)
        levels = [t.astype(np.float32)]
        for _ in range(MIP_LEVELS - 1):
            levels.append(np.asarray(cv2.pyrDown(levels[-1], borderType=cv2.BORDER_REFLECT), np.float32))
        out.append(tuple(levels))
    return tuple(out)


def sample_texture(tex_id: int, u: F32, v: F32, footprint: F32) -> F32:
    """Texture ``tex_id`` at (u, v) in tiles (wrapping), from the mip level whose texel matches
    ``footprint`` (the pixel's size in tiles)."""
    pyramid = textures()[tex_id]
    size0 = pyramid[0].shape[0]
    level = np.clip(np.floor(np.log2(np.maximum(footprint * size0, 1.0))), 0, MIP_LEVELS - 1).astype(np.int8)
    out = np.empty(len(u), np.float32)
    for lv in np.unique(level):
        k = level == lv
        img = pyramid[int(lv)]
        n = img.shape[0]
        iu = (np.floor(u[k] * n).astype(np.int64)) % n
        iv = (np.floor(v[k] * n).astype(np.int64)) % n
        out[k] = img[iv, iu]
    return out


def surface_normals(height: F32, resolution_m: float) -> F32:
    """(H, W, 3) unit normals of the heightfield smoothed over 1.5 cells (flat-topped cells on a slope
    shade as the slope)."""
    smooth = cv2.GaussianBlur(np.asarray(height, np.float32), (0, 0), 1.5)
    gx, gy = np.gradient(smooth, resolution_m)
    n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    out: F32 = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
    return out


class Lighting:
    """What the light of a :class:`Look` does on a heightfield: surface normals (smoothed heights) and a
    coarse shadow map of the static terrain and obstacles (1 = lit, 0 = in shadow)."""

    def __init__(self, height: F32, resolution_m: float, look: Look, normals: F32 | None = None) -> None:
        h = np.asarray(height, np.float32)
        # the normals do not depend on the look: a scene computes them once and passes them on
        self.normals = normals if normals is not None else surface_normals(h, resolution_m)
        self.resolution_m = resolution_m
        self.shadow = self._shadow(h, resolution_m, look)

    @staticmethod
    def _shadow(h: F32, res: float, look: Look) -> F32:
        k = SHADOW_COARSEN
        nx, ny = (h.shape[0] // k) * k, (h.shape[1] // k) * k
        coarse = h[:nx, :ny].reshape(nx // k, k, ny // k, k)
        top, mean = coarse.max(axis=(1, 3)), coarse.mean(axis=(1, 3))
        cres = res * k
        sx, sy, sz = (float(c) for c in look.sun_dir)
        horiz = math.hypot(sx, sy)
        tan_e = sz / max(horiz, 1e-6)
        ux, uy = sx / max(horiz, 1e-6), sy / max(horiz, 1e-6)
        m = max(abs(ux), abs(uy))
        step_m = cres / m
        reach = float(top.max() - mean.min())
        steps = int(min(math.ceil(reach / (tan_e * step_m)) + 1, 400)) if tan_e > 0 else 0
        lit = np.ones(top.shape, bool)
        H, W = top.shape
        for s in range(1, steps + 1):
            di, dj = int(round(s * ux / m)), int(round(s * uy / m))
            if abs(di) >= H or abs(dj) >= W:
                break
            # occluder at cell (i + di, j + dj) shades (i, j) when it rises above the sun ray
            src = top[max(di, 0):H + min(di, 0), max(dj, 0):W + min(dj, 0)]
            dst = (slice(max(-di, 0), H + min(-di, 0)), slice(max(-dj, 0), W + min(-dj, 0)))
            lit[dst] &= src <= mean[dst] + np.float32(s * step_m * tan_e + 0.02)
        out = cv2.GaussianBlur(lit.astype(np.float32), (3, 3), 0)
        full = np.ones(h.shape, np.float32)
        full[:nx, :ny] = np.repeat(np.repeat(out, k, axis=0), k, axis=1)
        return full


def shade(look: Look, lighting: Lighting, cls: NDArray[np.uint8], cell: NDArray[np.intp], face: NDArray[np.bool_],
          pos: F32, d: F32, t: F32, focal_px: float, blotches: F32, ground_z: F32,
          person: tuple[float, float, float, float] | None) -> F32:
    """Linear RGB radiance of every ray (N, 3): surfaces shaded under the look's sun and sky, the sky
    where nothing is hit. ``pos`` (N, 3) hit points, ``d`` (N, 3) unit ray directions, ``t`` ranges [m],
    ``cell`` padded flat cell indices (-1: sky), ``blotches`` the world's coarse albedo variation per cell
    (-1..1, :func:`blotches_of`), ``ground_z`` the terrain height under each hit (a
    person's clothing is banded by the height above it), ``person`` (x, y, radius, top) or None."""
    n = len(cls)
    out = np.empty((n, 3), np.float32)
    sky = cell < 0
    out[sky] = _sky(look, d[sky])
    hit = ~sky
    if not hit.any():
        return out
    c = cls[hit].astype(np.intp)
    p, dh, th = pos[hit], d[hit], t[hit]
    ci = cell[hit]
    smooth_normal = lighting.normals.reshape(-1, 3)[ci]
    # a face of a millimetre step in rough ground is ground, not a wall (the smoothed surface is level there)
    fh = face[hit] & (smooth_normal[:, 2] < MICRO_FACE_NZ)
    # variant per metre block (objects, vehicles, houses, people differ from one another)
    block = (np.floor(p[:, 0]).astype(np.int64) * 73856093) ^ (np.floor(p[:, 1]).astype(np.int64) * 19349663)
    variant = np.where(_HAS_VARIANTS[c], block % VARIANTS, 0).astype(np.intp)
    base = look.albedo[c, variant]
    is_person = c == int(T.PERSON)
    if is_person.any():
        above = p[is_person, 2] - ground_z[hit][is_person]
        lo, hi = PERSON_BANDS_M
        shirt = look.albedo[int(T.PERSON), (variant[is_person] + 1) % VARIANTS]
        base[is_person] = np.where((above < lo)[:, None], base[is_person],
                                   np.where((above < hi)[:, None], shirt, look.skin[variant[is_person]]))
    glass = np.zeros(len(c), bool)
    is_vehicle = c == int(T.VEHICLE)
    if is_vehicle.any():  # a vehicle's windows: a band of dark glass that mirrors the sky
        above = p[is_vehicle, 2] - ground_z[hit][is_vehicle]
        glass[np.flatnonzero(is_vehicle)[(above > WINDOWS_M[0]) & (above < WINDOWS_M[1])]] = True
    # texture in world coordinates: ground (x, y), faces (x + y, z)
    scale = look.texture_scale_m[c]
    u = np.where(fh, p[:, 0] + p[:, 1], p[:, 0]) / scale
    v = np.where(fh, p[:, 2], p[:, 1]) / scale
    footprint = th / np.float32(focal_px) / scale / np.maximum(np.abs(dh[:, 2]) * ~fh + fh * 0.7, 0.2)
    tex = np.zeros(len(c), np.float32)
    tids = look.texture[c]
    for tid in np.unique(tids):
        k = tids == tid
        tex[k] = sample_texture(int(tid), u[k], v[k], footprint[k])
    blotch = blotches.ravel()[ci]
    factor = np.clip(1.0 + look.texture_contrast[c] * tex, 0.2, 2.5) * (1.0 + look.blotch[c] * blotch)
    albedo = base * factor[:, None]
    # normals: the smoothed heightfield on tops; a face turned to the camera
    normal = smooth_normal.copy()
    if fh.any():
        fd = -dh[fh, :2]
        fd /= np.maximum(np.linalg.norm(fd, axis=1, keepdims=True), 1e-6)
        normal[fh] = np.column_stack([fd, np.zeros(len(fd), np.float32)])
    cos_sun = np.clip(normal @ look.sun_dir, 0.0, None)
    lit = lighting.shadow.ravel()[ci]
    if person is not None:
        lit = lit * ~_in_person_shadow(p, look, person)
    sky_vis = 0.6 + 0.4 * normal[:, 2]
    light = look.sun_rgb[None, :] * (cos_sun * lit)[:, None] + look.ambient_rgb[None, :] * sky_vis[:, None]
    radiance = albedo * light
    wet = (c == int(T.MUD)) & ~fh
    if wet.any():  # mud is wet: it mirrors the sky at grazing angles (Schlick's Fresnel term)
        nw, dw = normal[wet], dh[wet]
        cos_i = np.clip(-(dw * nw).sum(1), 0.0, 1.0)
        mirror = dw + 2.0 * cos_i[:, None] * nw
        fresnel = 0.02 + 0.98 * (1.0 - cos_i) ** 5
        wetness = look.wetness * np.clip(0.6 + 0.6 * blotch[wet], 0.0, 1.0)
        k = (fresnel * wetness)[:, None]
        radiance[wet] = (1.0 - k) * radiance[wet] + k * _sky(look, mirror.astype(np.float32)) * look.sky_gain
    if glass.any():
        g_dir = dh[glass] - 2.0 * (dh[glass] * normal[glass]).sum(1, keepdims=True) * normal[glass]
        radiance[glass] = 0.02 * light[glass] + 0.35 * _sky(look, g_dir.astype(np.float32)) * look.sky_gain
    out[hit] = radiance
    return out


def blotches_of(albedo: NDArray[np.int8], sigma_cells: float = 3.0) -> F32:
    """The coarse part of the world's per-cell albedo (-1..1): its speckle, one value per 2 cm cell,
    would alias into streaks on ground seen at a grazing angle."""
    a = albedo.astype(np.float32) / np.float32(127.0)
    b = np.asarray(cv2.GaussianBlur(a, (0, 0), sigma_cells), np.float32)
    return (b / max(float(np.abs(b).max()), 1e-6)).astype(np.float32)


def _in_person_shadow(p: F32, look: Look, person: tuple[float, float, float, float]) -> NDArray[np.bool_]:
    """Points whose ray to the sun passes through the person's cylinder."""
    px, py, radius, top = person
    sx, sy, sz = (float(c) for c in look.sun_dir)
    horiz = math.hypot(sx, sy)
    ux, uy = sx / max(horiz, 1e-6), sy / max(horiz, 1e-6)
    wx, wy = px - p[:, 0], py - p[:, 1]
    along = wx * ux + wy * uy
    across = np.abs(wx * uy - wy * ux)
    height_there = p[:, 2] + along * (sz / max(horiz, 1e-6))
    hidden: NDArray[np.bool_] = (along > radius) & (across < radius) & (height_there < top)
    return hidden


def _sky(look: Look, d: F32) -> F32:
    """Sky radiance along unit directions ``d`` (N, 3): horizon-zenith gradient, sun glow, clouds."""
    up = np.clip(d[:, 2], 0.0, 1.0)
    g = np.sqrt(up)[:, None]
    col = look.sky_horizon[None, :] * (1 - g) + look.sky_zenith[None, :] * g
    glow = np.clip(d @ look.sun_dir, 0.0, 1.0) ** 48
    col = col + look.sun_rgb[None, :] * (0.35 * glow)[:, None]
    # a cloud layer: the direction projected on a plane above the camera
    z = np.maximum(d[:, 2], 0.05)
    u, v = d[:, 0] / z * 0.15, d[:, 1] / z * 0.15
    n = look.clouds.shape[0]
    dens = look.clouds[(np.floor(v * n).astype(np.int64)) % n, (np.floor(u * n).astype(np.int64)) % n]
    cover = np.clip((dens - (1.0 - look.cloud_cover)) * 3.0, 0.0, 1.0) * np.clip(d[:, 2] * 4, 0, 1)
    white = np.float32(0.75) + 0.25 * (1 - dens)
    result: F32 = (col * (1 - cover)[:, None] + white[:, None] * cover[:, None]).astype(np.float32)
    return result


@cache
def _radius2(h: int, w: int) -> F32:
    """Squared distance of each pixel from the image centre, 1 at the corners (the vignetting falloff)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2: F32 = (((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)).astype(np.float32)
    r2.setflags(write=False)
    return r2


def finish(radiance: F32, exposure: Exposure, rng: np.random.Generator) -> NDArray[np.uint8]:
    """An (H, W, 3) linear radiance image through the camera: auto-exposure (mean to 0.18) with the
    frame's offset, white balance, motion blur, vignetting, shot and read noise, sRGB 8 bit."""
    img = np.asarray(radiance, np.float32)
    lum = float(np.mean(img @ np.array([0.2126, 0.7152, 0.0722], np.float32)))
    gain = 0.18 / max(lum, 1e-4) * 2.0 ** exposure.stops
    img = img * (np.float32(gain) * np.asarray(exposure.white_balance, np.float32))
    if exposure.blur_px >= 0.5:
        length = int(round(exposure.blur_px)) * 2 + 1
        k = np.zeros((length, length), np.float32)
        c = length // 2
        dx, dy = math.cos(exposure.blur_angle_rad), math.sin(exposure.blur_angle_rad)
        for s in np.linspace(-exposure.blur_px, exposure.blur_px, 2 * length):
            k[int(round(c + s * dy)), int(round(c + s * dx))] = 1.0
        img = np.asarray(cv2.filter2D(img, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT), np.float32)
    img = img * (1.0 - exposure.vignette * _radius2(*img.shape[:2]))[:, :, None]
    img = np.clip(img, 0.0, None)
    noise = rng.standard_normal(img.shape, dtype=np.float32)
    img = img + noise * np.sqrt(exposure.read_noise ** 2 + exposure.shot_noise ** 2 * img)
    return linear_to_srgb8(img)
