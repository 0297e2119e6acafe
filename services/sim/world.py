"""The simulated world: the static course (:mod:`services.sim.terrain`) plus the walking person, with the
ground-truth accessors the accuracy harness uses and a mutable :class:`Scene` the sensors render.

Two courses (:mod:`services.sim.courses`), built by :func:`make_world`; :func:`default_world` is the first.
Frames follow REP-103: ``odom`` x forward, y left, z up [m]; the course frame is ``odom``. Heights are the
top surface of a 2.5-D heightfield of flat-topped cells (obstacles are raised blocks in it), indexed
``[ix, iy]`` on ``World.geometry`` (docs/conventions.md). Outside the course the ground is z = 0, lawn.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from common.classes import TerrainClass
from common.errors import ConfigError
from common.geometry import GridGeometry
from services.sim import course as C
from services.sim.courses import CourseName, blocks
from services.sim.courses.blocks_terrain import build_blocks_terrain
from services.sim.photometric import Lighting, Look, blotches_of, surface_normals
from services.sim.raycast import Field
from services.sim.route import Lap
from services.sim.terrain import Terrain, build_terrain

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
U8 = NDArray[np.uint8]
ArrayLike = NDArray[np.floating] | float


class World:
    """The course for one seed: static rasters, the patches, the person and the lap driven (``lap``,
    default the first course's), all functions of time ``t`` [s since the simulation started]."""

    def __init__(self, terrain: Terrain, walker: C.Walker = C.WALKER, lap: Lap | None = None) -> None:
        self.terrain = terrain
        self.walker = walker
        self.lap = lap if lap is not None else Lap()

    @property
    def geometry(self) -> GridGeometry:
        """The ground-truth grid: cells of ``resolution_m`` over the course, centre of [0, 0] at ``origin``."""
        return self.terrain.geometry

    def patches(self) -> tuple[C.Patch, ...]:
        """Every surface patch with its rectangle, class and nominal step/roughness/slope."""
        return self.terrain.patches

    def person_xy(self, t: float = 0.0) -> tuple[float, float]:
        """Where the person stands at ``t`` [s] (x, y) [m]."""
        return self.walker.position(t)

    def _person_mask(self, x: NDArray[np.floating], y: NDArray[np.floating], t: float) -> NDArray[np.bool_]:
        px, py = self.person_xy(t)
        inside: NDArray[np.bool_] = np.hypot(x - px, y - py) <= self.walker.radius_m
        return inside

    def person_footprint(self, t: float) -> tuple[tuple[slice, slice], NDArray[np.bool_], float]:
        """The person at ``t``: an index window (clipped to the grid), the footprint mask inside it, and
        the height of the head [m] (standing on the mean ground under the footprint)."""
        g = self.geometry
        px, py = self.person_xy(t)
        rad = self.walker.radius_m + g.resolution_m
        i0, j0 = g.index_of(np.array([px - rad, py - rad]))
        i1, j1 = g.index_of(np.array([px + rad, py + rad]))
        win = (slice(max(int(i0), 0), min(int(i1) + 1, g.shape[0])),
               slice(max(int(j0), 0), min(int(j1) + 1, g.shape[1])))
        x = g.origin_xy_m[0] + np.arange(win[0].start, win[0].stop) * g.resolution_m
        y = g.origin_xy_m[1] + np.arange(win[1].start, win[1].stop) * g.resolution_m
        mask = self._person_mask(x[:, None], y[None, :], t)
        ground = self.terrain.height_m[win][mask]
        top = (float(np.mean(ground)) if ground.size else 0.0) + self.walker.height_m
        return win, mask, top

    def _lookup(self, x: ArrayLike, y: ArrayLike,
                t: float) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.bool_], NDArray[np.bool_]]:
        """Clipped cell indices of the points, whether they lie on the grid, and whether their cell is the
        person's (decided on the cell centre, as in :meth:`heightfield`)."""
        g = self.geometry
        xy = np.stack(np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64)), axis=-1)
        ix, iy = g.index_of(xy)
        inside = g.contains(ix, iy)
        cx, cy = g.origin_xy_m[0] + ix * g.resolution_m, g.origin_xy_m[1] + iy * g.resolution_m
        person = inside & self._person_mask(cx, cy, t)
        return np.clip(ix, 0, g.shape[0] - 1), np.clip(iy, 0, g.shape[1] - 1), inside, person

    def height_at(self, x: ArrayLike, y: ArrayLike, t: float = 0.0) -> F64:
        """True height [m] at ``(x, y)`` [m, odom] (broadcast) at time ``t`` [s]: the cell's top; 0 outside."""
        ix, iy, inside, person = self._lookup(x, y, t)
        z = np.where(inside, self.terrain.height_m[ix, iy].astype(np.float64), 0.0)
        out: F64 = np.where(person, self.person_footprint(t)[2], z)
        return out

    def class_at(self, x: ArrayLike, y: ArrayLike, t: float = 0.0) -> U8:
        """True class id at ``(x, y)`` [m, odom] (broadcast) at time ``t`` [s]; lawn outside the course."""
        ix, iy, inside, person = self._lookup(x, y, t)
        c = np.where(inside, self.terrain.class_id[ix, iy], np.uint8(C.LAWN_CLASS))
        out: U8 = np.where(person, np.uint8(TerrainClass.PERSON), c).astype(np.uint8)
        return out

    def heightfield(self, t: float = 0.0) -> tuple[F32, U8]:
        """Copies of the full (nx, ny) height [m] and class grids with the person stamped in at ``t``."""
        h, c = self.terrain.height_m.copy(), self.terrain.class_id.copy()
        win, mask, top = self.person_footprint(t)
        h[win][mask] = top
        c[win][mask] = TerrainClass.PERSON
        return h, c

    def scene(self) -> Scene:
        """A private, mutable copy for rendering (see :class:`Scene`)."""
        return Scene(self)


class Scene:
    """The world prepared for ray casting at one instant: a padded :class:`Field` plus the camera albedo.

    :meth:`set_time` moves the person: it restores the cells it covered and stamps it at the new place,
    so only a small window changes per frame.
    """

    def __init__(self, world: World) -> None:
        self.world = world
        t = world.terrain
        self.field = Field.padded(t.height_m, t.class_id, t.geometry, int(C.LAWN_CLASS))
        self.albedo = np.zeros(self.field.height.shape, np.int8)
        self.albedo[1:-1, 1:-1] = t.albedo
        self.ground = self.field.height.copy()  # the padded terrain without the person
        self._blotches: NDArray[np.float32] | None = None
        self._normals: NDArray[np.float32] | None = None
        self.person: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # x, y, radius, top [m]
        self._stamped: tuple[slice, slice] | None = None
        self.t: float | None = None
        self._lighting: dict[int, tuple[Look, Lighting]] = {}
        self.set_time(0.0)

    @property
    def blotches(self) -> NDArray[np.float32]:
        """The coarse albedo variation per padded cell (photometric camera)."""
        if self._blotches is None:
            self._blotches = blotches_of(self.albedo)
        return self._blotches

    def lighting(self, look: Look) -> Lighting:
        """The normals and shadow map of the terrain under ``look``'s sun (kept for the latest few looks)."""
        hit = self._lighting.get(id(look))
        if hit is not None and hit[0] is look:
            return hit[1]
        if len(self._lighting) >= 4:
            self._lighting.pop(next(iter(self._lighting)))
        res = self.field.geometry.resolution_m
        if self._normals is None:
            self._normals = surface_normals(self.ground, res)
        light = Lighting(self.ground, res, look, self._normals)
        self._lighting[id(look)] = (look, light)
        return light

    def set_time(self, t: float) -> None:
        """Put the person where it is at ``t`` [s]."""
        if self.t == t:
            return
        terrain = self.world.terrain
        if self._stamped is not None:
            wx, wy = self._stamped
            pad = (slice(wx.start + 1, wx.stop + 1), slice(wy.start + 1, wy.stop + 1))
            self.field.height[pad] = terrain.height_m[self._stamped]
            self.field.classes[pad] = terrain.class_id[self._stamped]
        win, mask, top = self.world.person_footprint(t)
        pad = (slice(win[0].start + 1, win[0].stop + 1), slice(win[1].start + 1, win[1].stop + 1))
        self.field.height[pad][mask] = top
        self.field.classes[pad][mask] = np.uint8(TerrainClass.PERSON)
        self._stamped = win
        px, py = self.world.person_xy(t)
        self.person = (px, py, self.world.walker.radius_m, top)
        self.t = t


@lru_cache(maxsize=4)
def default_world(seed: int = 0, resolution_m: float = 0.02) -> World:
    """The course built for ``seed`` at ``resolution_m`` [m/cell] (cached: building takes ~0.3 s at 2 cm)."""
    return World(build_terrain(seed, resolution_m))


@lru_cache(maxsize=4)
def _blocks_world(seed: int, resolution_m: float) -> World:
    lay = blocks.layout(seed)
    return World(build_blocks_terrain(seed, resolution_m), lay.walker, Lap(blocks.route_pieces()))


def make_world(course: CourseName = "lanes", seed: int = 0, resolution_m: float = 0.02) -> World:
    """The world of ``course`` for ``seed`` at ``resolution_m`` [m/cell] (cached): ``"lanes"`` is
    ``default_world(seed, resolution_m)`` (the same object the rig uses), ``"blocks"`` the second course,
    with its own lap and person (~0.2 s to build at 2 cm)."""
    if course == "lanes":
        return default_world(seed, resolution_m)
    if course == "blocks":
        return _blocks_world(seed, resolution_m)
    raise ConfigError(f"unknown course {course!r}")
