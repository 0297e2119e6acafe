"""The second course, ``blocks``: separate features on flat ground, laid out along a lap from the seed.

Independent of the first course (:mod:`services.sim.course`): its own generator and its own seed stream
(:func:`streams`). The course covers x 0..32 m, y -8..8 m of ``odom``; the lap is a rounded
rectangle (centre line x 2..30, y -6..6, corners of 2 m, 76.6 m) driven counter-clockwise from (4, -6)
facing +x. Its four straight legs (24, 8, 24, 8 m) carry, in a random order, with random gaps (at least
1 m of flat ground between features, 1 m clear of the corners) and random sizes:

- kerbs (single steps up) of 5, 10, 15, 20, 25 cm, each twice: edge across the leg (met at 0 deg) and
  edge diagonal to it (45 deg); slabs 2 m wide with a 0.5-1.2 m top, driven over, dropping back at the end;
- a staircase of 2-4 steps (rise 15-20 cm, tread 0.3 m), a 0.9-1.2 m landing and as many steps down;
- a strip of tall grass (class vegetation, 5 cm tufts over 30 %), 2.5-3 m, driven through;
- two holes, 20-40 cm deep, 0.5-1 m on each side, 0.6-0.8 m beside the centre line (left or right);
- planar slopes of 10, 20, 30 deg on the infield side of the long legs: faces 3-3.5 m along the leg and
  2-2.5 m up the fall line, rising away from the leg from 1.2-1.5 m beside it, then a 0.5 m crest.

Every size and position is a whole number of 2 cm, so no boundary falls on a cell centre at 1 or 2 cm.
This module is data only; :mod:`services.sim.courses.blocks_terrain` turns it into rasters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from common.classes import TerrainClass
from services.sim.course import Feature, Patch, Rect, Walker
from services.sim.route import Piece, rounded_rect_pieces

F64 = NDArray[np.float64]
Kind = Literal["kerb", "stairs", "grass", "hole", "slope"]

#: Course extent [m] in odom (x0, y0, x1, y1) and the lap's centre line (a rounded rectangle).
EXTENT = (0.0, -8.0, 32.0, 8.0)
ROUTE_RECT = (2.0, -6.0, 30.0, 6.0)
CORNER_RADIUS_M = 2.0
#: Spawn key of this course's seed stream (the first course draws from ``default_rng([seed, 1])``).
SEED_KEY = 0xB10C5
KERB_STEPS_M = (0.05, 0.10, 0.15, 0.20, 0.25)
SLOPES_DEG = (10.0, 20.0, 30.0)
TREAD_M = 0.30
#: Half widths [m] across the leg: kerb slabs and stairs, their patches, the grass strip.
SLAB_HALF_M = 1.0
PATCH_HALF_M = 0.8
GRASS_HALF_M = 1.2
#: Patch extent before/after a straight edge, and on either side of a diagonal edge's centre [m].
EDGE_PATCH_M = 0.7
DIAGONAL_PATCH_M = 1.4
#: Flat ground between features along a leg, and clear of the corners at either end of it [m].
GAP_M = 1.0
LEG_MARGIN_M = 1.0
SLOPE_CREST_M = 0.5
TUFT_M = 0.05
FEATURES: dict[str, Feature] = {"kerb": "edge", "stairs": "edge", "grass": "tufts", "hole": "hole",
                                "slope": "none"}
ROUGHNESS_M: dict[str, float] = {"kerb": 0.003, "stairs": 0.003, "grass": 0.02, "hole": 0.005, "slope": 0.01}
CLASSES: dict[str, TerrainClass] = {"kerb": TerrainClass.PAVEMENT, "stairs": TerrainClass.SMOOTH_ROAD,
                                    "grass": TerrainClass.VEGETATION, "hole": TerrainClass.MUD,
                                    "slope": TerrainClass.LOW_GRASS}
#: Off-track ground and the track (within ``TRACK_HALF_WIDTH_M`` of the centre line).
LAWN_ROUGHNESS_M = 0.005
TRACK_ROUGHNESS_M = 0.003
TRACK_HALF_WIDTH_M = 1.25
_Q = 0.02  # grid of every size and position [m]


def streams(seed: int) -> list[np.random.Generator]:
    """The course's generators (layout, features, texture, albedo), from a seed stream disjoint from every
    ``default_rng([...])`` list the simulator seeds (the spawn key is mixed in after the padded seed)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed, spawn_key=(SEED_KEY,)).spawn(4)]


def route_pieces() -> tuple[Piece, ...]:
    """The lap: straight legs (pieces 0, 2, 4, 6) and quarter turns of :data:`CORNER_RADIUS_M`."""
    return rounded_rect_pieces(ROUTE_RECT, CORNER_RADIUS_M)


@dataclass(frozen=True)
class Leg:
    """A straight piece of the lap: driving from ``start_xy`` along the unit ``axis`` for ``length_m``.
    Lane coordinates: ``u`` along the axis from the start [m], ``v`` to the left (the infield) [m]."""

    name: str
    start_xy: tuple[float, float]
    axis: tuple[int, int]
    length_m: float
    s0_m: float  # where the leg begins along the lap [m]

    def lane(self, x: F64, y: F64) -> tuple[F64, F64]:
        """(u, v) [m] of odom points (x, y) [m]."""
        px, py = x - self.start_xy[0], y - self.start_xy[1]
        dx, dy = self.axis
        return px * dx + py * dy, py * dx - px * dy

    def point(self, u: float, v: float) -> tuple[float, float]:
        """The odom (x, y) [m] of lane point (u, v) [m]."""
        dx, dy = self.axis
        return self.start_xy[0] + u * dx - v * dy, self.start_xy[1] + u * dy + v * dx

    def points(self, u: F64, v: F64) -> tuple[F64, F64]:
        """The odom (x, y) [m] of lane points (u, v) [m] (broadcast)."""
        dx, dy = self.axis
        return self.start_xy[0] + u * dx - v * dy, self.start_xy[1] + u * dy + v * dx

    def rect(self, u0: float, u1: float, v0: float, v1: float) -> Rect:
        """The odom rectangle of the lane rectangle u0..u1 x v0..v1 [m]."""
        (ax, ay), (bx, by) = self.point(u0, v0), self.point(u1, v1)
        return Rect(*(round(c, 6) for c in (min(ax, bx), min(ay, by), max(ax, bx), max(ay, by))))


def legs() -> tuple[Leg, ...]:
    names = ("south", "east", "north", "west")
    straight = [p for p in route_pieces() if p.radius == 0.0]
    return tuple(Leg(n, p.start, (round(math.cos(p.heading)), round(math.sin(p.heading))), p.length, p.s0)
                 for n, p in zip(names, straight, strict=True))


@dataclass(frozen=True)
class Block:
    """One feature on a leg; its footprint runs ``u0_m .. u0_m + length_m`` along the leg [m].

    ``step_m``: kerb or riser height, hole depth, tuft height; ``angle_deg``: the angle between a kerb's
    edge and the leg's perpendicular (0 = met straight on, 45 = diagonal); ``sign``: which way a diagonal
    runs (+1: the left end of the edge comes later) or on which side a hole/slope lies (+1 left);
    ``top_m``: a kerb's top (at its longest) or the stairs' landing; ``offset_m``: distance of a hole's or
    slope's near side from the centre line; ``width_m``: a hole's size across, a slope's fall-line length.
    """

    kind: Kind
    name: str
    length_m: float
    step_m: float = 0.0
    angle_deg: float = 0.0
    sign: int = 1
    top_m: float = 0.0
    n_steps: int = 0
    slope_deg: float = 0.0
    offset_m: float = 0.0
    width_m: float = 0.0
    leg: int = -1
    u0_m: float = 0.0

    def edge_a(self, v: F64) -> F64:
        """A kerb's edge line: distance [m] from the footprint's start along the leg, at lateral ``v``."""
        if self.angle_deg == 0.0:
            return np.zeros_like(v)
        out: F64 = SLAB_HALF_M + self.sign * v
        return out

    def side(self) -> tuple[float, float]:
        """Lateral range (v0, v1) [m] of a hole or a slope face."""
        near, far = self.offset_m, self.offset_m + self.width_m
        return (near, far) if self.sign > 0 else (-far, -near)

    def patch_lane_rect(self) -> tuple[float, float, float, float]:
        """The patch in lane coordinates (u0, u1, v0, v1) [m]."""
        u, h = self.u0_m, PATCH_HALF_M
        if self.kind == "kerb" and self.angle_deg == 0.0:
            return u - EDGE_PATCH_M, u + EDGE_PATCH_M, -h, h
        if self.kind == "kerb":
            return u + SLAB_HALF_M - DIAGONAL_PATCH_M, u + SLAB_HALF_M + DIAGONAL_PATCH_M, -h, h
        if self.kind == "stairs":
            return u - EDGE_PATCH_M, u + (self.n_steps - 1) * TREAD_M + 0.6, -h, h
        if self.kind == "grass":
            return u, u + self.length_m, -GRASS_HALF_M, GRASS_HALF_M
        return (u, u + self.length_m, *self.side())

    def footprint(self) -> tuple[float, float, float, float]:
        """Lane rectangle (u0, u1, v0, v1) [m] of the cells the block changes."""
        u0, u1 = self.u0_m, self.u0_m + self.length_m
        if self.kind in ("kerb", "stairs"):
            return u0, u1, -SLAB_HALF_M, SLAB_HALF_M
        if self.kind == "grass":
            return u0, u1, -GRASS_HALF_M, GRASS_HALF_M
        v0, v1 = self.side()
        if self.kind == "slope":
            v0, v1 = (v0, v1 + SLOPE_CREST_M) if self.sign > 0 else (v0 - SLOPE_CREST_M, v1)
        return u0, u1, v0, v1

    def lane_bounds(self) -> tuple[float, float, float, float]:
        """Lane rectangle (u0, u1, v0, v1) [m] holding the block's footprint and its patch."""
        f, p = self.footprint(), self.patch_lane_rect()
        return min(f[0], p[0]), max(f[1], p[1]), min(f[2], p[2]), max(f[3], p[3])


def _q(value: float) -> float:
    """``value`` [m] on the 2 cm grid."""
    return round(round(value / _Q) * _Q, 6)


def _specs(rng: np.random.Generator) -> list[Block]:
    """Every feature with its random sizes, not yet placed."""
    out: list[Block] = []
    for h in KERB_STEPS_M:
        cm = round(h * 100)
        top = _q(rng.uniform(0.9, 1.2))
        out.append(Block("kerb", f"kerb_{cm}cm_0deg", top, h, 0.0, top_m=top))
        top = _q(rng.uniform(0.5, 0.8))
        sign = int(rng.choice([-1, 1]))
        out.append(Block("kerb", f"kerb_{cm}cm_45deg", 2 * SLAB_HALF_M + top, h, 45.0, sign, top_m=top))
    n, rise, landing = int(rng.integers(2, 5)), int(rng.integers(15, 21)) / 100, _q(rng.uniform(0.9, 1.2))
    out.append(Block("stairs", f"stairs_{n}x{round(rise * 100)}cm_0deg", _q(2 * (n - 1) * TREAD_M + landing),
                     rise, top_m=landing, n_steps=n))
    out.append(Block("grass", "tall_grass", _q(rng.uniform(2.5, 3.0)), TUFT_M))
    for i in (1, 2):
        depth = int(rng.integers(20, 41)) / 100
        out.append(Block("hole", f"hole_{i}_{round(depth * 100)}cm", _q(rng.uniform(0.5, 1.0)), depth,
                         sign=int(rng.choice([-1, 1])), offset_m=_q(rng.uniform(0.6, 0.8)),
                         width_m=_q(rng.uniform(0.5, 1.0))))
    for deg in SLOPES_DEG:
        out.append(Block("slope", f"slope_{deg:.0f}deg", _q(rng.uniform(3.0, 3.5)), slope_deg=deg, sign=1,
                         offset_m=_q(rng.uniform(1.2, 1.5)), width_m=_q(rng.uniform(2.0, 2.5))))
    return out


def _assign(rng: np.random.Generator, specs: list[Block], course_legs: tuple[Leg, ...]) -> list[list[Block]] | None:
    """Features per leg, longest first, each to a leg with room (slopes to the long legs, whose infield
    has room for them) with a chance in proportion to the room left there; None when one does not fit."""
    cap = [leg.length_m - 2 * LEG_MARGIN_M for leg in course_legs]
    longest = max(leg.length_m for leg in course_legs)
    on: list[list[Block]] = [[] for _ in course_legs]
    jitter = rng.uniform(0.0, 1.0, len(specs))
    for i in sorted(range(len(specs)), key=lambda i: (specs[i].kind != "slope", -specs[i].length_m, jitter[i])):
        b = specs[i]
        need = [sum(x.length_m for x in on[k]) + len(on[k]) * GAP_M + b.length_m for k in range(len(on))]
        ok = [k for k in range(len(on)) if need[k] <= cap[k]
              and (b.kind != "slope" or course_legs[k].length_m == longest)]
        if not ok:
            return None
        room = np.array([cap[k] - need[k] + 0.1 for k in ok])
        on[ok[int(rng.choice(len(ok), p=room / room.sum()))]].append(b)
    return on


def _place(rng: np.random.Generator, specs: list[Block], course_legs: tuple[Leg, ...]) -> tuple[Block, ...]:
    """Assign the features to legs (:func:`_assign`, retried until all fit), shuffle each leg's order and
    spread its spare length over its gaps at random."""
    for _ in range(100):
        on = _assign(rng, specs, course_legs)
        if on is not None:
            break
    else:
        raise RuntimeError("blocks course: the features do not fit on the legs")
    placed: list[Block] = []
    for k, blocks in enumerate(on):
        blocks = [blocks[int(i)] for i in rng.permutation(len(blocks))]
        cap = course_legs[k].length_m - 2 * LEG_MARGIN_M
        slack = cap - sum(b.length_m for b in blocks) - (len(blocks) - 1) * GAP_M
        # whole 2 cm units, so that every position stays on the grid
        extra = rng.multinomial(int(slack / _Q + 1e-6), rng.dirichlet(np.ones(len(blocks) + 1)))
        u = LEG_MARGIN_M + int(extra[0]) * _Q
        for b, e in zip(blocks, extra[1:], strict=True):
            placed.append(replace(b, leg=k, u0_m=_q(u)))
            u += b.length_m + GAP_M + int(e) * _Q
    return tuple(placed)


@dataclass(frozen=True)
class Layout:
    """The course for one seed: its legs, the placed features and the person walking in the infield."""

    seed: int
    legs: tuple[Leg, ...]
    blocks: tuple[Block, ...]
    walker: Walker

    def patch(self, b: Block) -> Patch:
        """``b`` as a :class:`Patch` with its nominal values (reported by ``World.patches()``)."""
        rect = self.legs[b.leg].rect(*b.patch_lane_rect())
        return Patch(b.name, rect, CLASSES[b.kind], b.step_m, ROUGHNESS_M[b.kind], b.slope_deg, FEATURES[b.kind])

    def patches(self) -> tuple[Patch, ...]:
        return tuple(self.patch(b) for b in self.blocks)


@lru_cache(maxsize=16)
def layout(seed: int) -> Layout:
    """The layout of ``seed`` (cheap: no rasters)."""
    rng = streams(seed)[0]
    course_legs = legs()
    blocks = _place(rng, _specs(rng), course_legs)
    x_walk = _q(rng.uniform(8.0, 24.0))
    return Layout(seed, course_legs, blocks, Walker((x_walk, -1.2), (x_walk, 1.2)))
