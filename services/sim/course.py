"""The terrain course as data: lanes of surface patches, obstacles, the hole, the walking person.

Everything here is a plain description; :mod:`services.sim.terrain` turns it into a heightfield. The
course covers x 0..20 m, y -6..6 m of the ``odom`` frame (which coincides with the course frame: the
odometry starts at the true start pose). The route (:mod:`services.sim.route`) is a rounded rectangle
through it: along the south lane (+x), up the east leg (+y), back along the north lane (-x), down the
west leg (-y). Each lane carries a height profile along its driving direction: every segment has a
slope and may carry features (ruts, stones, tufts, an edge facing the approaching vehicle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from common.classes import TerrainClass

Feature = Literal["none", "ruts", "stones", "tufts", "edge", "hole"]
Axis = Literal["+x", "-x", "+y", "-y"]

#: Course extent [m] in odom: x0, y0, x1, y1.
COURSE = (0.0, -6.0, 20.0, 6.0)
#: The route's centre line: a rectangle x 1.75..18.25, y -4.25..4.25 [m] with corners rounded to 1.5 m.
ROUTE_RECT = (1.75, -4.25, 18.25, 4.25)
ROUTE_CORNER_RADIUS_M = 1.5
#: Where an edge sits inside its patch, as a fraction of the patch length along the driving direction.
EDGE_AT = 0.6


@dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle [x0, x1) x [y0, y1) [m] in odom."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def center(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)

    @property
    def size(self) -> tuple[float, float]:
        return (self.x1 - self.x0, self.y1 - self.y0)


@dataclass(frozen=True)
class Patch:
    """One surface of known geometry: where it is, its class and its nominal (ground-truth) values.

    ``step_m`` is the height of its discrete features (rut depth, stone/tuft height, edge or riser, hole
    depth), ``roughness_m`` the standard deviation of the surface about its relief (the surface without
    the random texture), ``slope_deg`` the inclination of its base plane. ``table8`` marks the six
    surfaces of the paper's Table 8.
    """

    name: str
    rect: Rect
    cls: TerrainClass
    step_m: float
    roughness_m: float
    slope_deg: float
    feature: Feature = "none"
    table8: bool = False


@dataclass(frozen=True)
class Segment:
    """A piece of a lane, ``length_m`` along the driving direction, with its slope (signed: + = uphill
    when driving). A segment with a ``patch`` name is a :class:`Patch` across the lane's width; one without
    is plain track (asphalt). A feature ``edge`` is a step up of ``step_m`` at :data:`EDGE_AT` of the
    length, facing the approaching vehicle; ``ruts``, ``stones`` and ``tufts`` have height ``step_m``."""

    length_m: float
    slope_deg: float = 0.0
    patch: str | None = None
    cls: TerrainClass = TerrainClass.ASPHALT_ROAD
    step_m: float = 0.0
    roughness_m: float = 0.003
    feature: Feature = "none"
    table8: bool = False


@dataclass(frozen=True)
class Lane:
    """A straight stretch of the route: ``start`` is where driving begins, ``axis`` the driving direction,
    ``width_m`` the lateral extent of its patches. The last segment closes the height profile back to 0."""

    name: str
    start_xy: tuple[float, float]
    axis: Axis
    width_m: float
    segments: tuple[Segment, ...]


Shape = Literal["box", "cylinder", "dome", "gable"]


@dataclass(frozen=True)
class Obstacle:
    """A raised block standing on the terrain. ``size_m``: box/gable (lx, ly), cylinder/dome (radius, -)."""

    name: str
    shape: Shape
    center_xy: tuple[float, float]
    size_m: tuple[float, float]
    height_m: float
    cls: TerrainClass
    ridge_m: float = 0.0  # gable: extra height of the roof ridge (running along x) above the walls


@dataclass(frozen=True)
class Walker:
    """A person walking to and fro between ``a`` and ``b`` [m] at ``speed_mps``; a cylinder."""

    a: tuple[float, float]
    b: tuple[float, float]
    speed_mps: float = 1.0
    radius_m: float = 0.25
    height_m: float = 1.75

    def position(self, t_s: float) -> tuple[float, float]:
        """(x, y) [m] at time ``t_s`` [s]: starts at ``a``, turns round at each end (triangle wave)."""
        length = math.dist(self.a, self.b)
        phase = (self.speed_mps * t_s) % (2 * length)
        f = (phase if phase <= length else 2 * length - phase) / length
        return (self.a[0] + f * (self.b[0] - self.a[0]), self.a[1] + f * (self.b[1] - self.a[1]))


def _slope_back(rise_m: float, slope_deg: float) -> float:
    """Length [m] of a slope of ``slope_deg`` that undoes ``rise_m``."""
    return rise_m / math.tan(math.radians(slope_deg))


SOUTH = Lane("south", (3.25, -4.25), "+x", 2.5, (
    Segment(0.25),
    Segment(2.0, 0.5, "flat_asphalt", TerrainClass.ASPHALT_ROAD, 0.0, 0.003, table8=True),
    Segment(2.5, 2.0, "packed_dirt_ruts", TerrainClass.ROUGH_ROAD, 0.010, 0.012, "ruts", table8=True),
    Segment(2.5, -4.0, "gravel", TerrainClass.VERY_ROUGH_ROAD, 0.020, 0.025, "stones", table8=True),
    Segment(2.5, 3.0, "tufted_grass", TerrainClass.LOW_GRASS, 0.030, 0.030, "tufts", table8=True),
    Segment(3.75),
))
# The ramp edge rises 5 deg with a 10 cm edge (17.5 + 10 = 27.5 cm over 2 m) and a 15 deg slope takes it
# back down; the stair step rises 15 cm and a 10 deg slope takes it down.
_RAMP_TOP_M = 2.0 * math.tan(math.radians(5.0)) + 0.10
NORTH = Lane("north", (16.75, 4.25), "-x", 2.5, (
    Segment(0.5),
    Segment(2.0, 5.0, "ramp_edge_10cm", TerrainClass.SMOOTH_ROAD, 0.10, 0.005, "edge", table8=True),
    Segment(_slope_back(_RAMP_TOP_M, 15.0), -15.0, "slope_15deg", TerrainClass.SMOOTH_ROAD, roughness_m=0.005),
    Segment(0.5),
    Segment(2.0, 0.0, "stair_step_15cm", TerrainClass.PAVEMENT, 0.15, 0.006, "edge", table8=True),
    Segment(_slope_back(0.15, 10.0), -10.0, "slope_10deg", TerrainClass.SMOOTH_ROAD, roughness_m=0.005),
    Segment(6.62),
))
EAST = Lane("east", (18.25, -2.75), "+y", 2.5, (
    Segment(1.25),
    Segment(1.5, 12.0, "hill_up_12deg", TerrainClass.LOW_GRASS, roughness_m=0.010),
    Segment(1.5, -12.0, "hill_down_12deg", TerrainClass.LOW_GRASS, roughness_m=0.010),
    Segment(1.25),
))
LANES = (SOUTH, EAST, NORTH)

#: The negative obstacle beside the north lane: 0.6 m square, 30 cm deep, muddy bottom.
HOLE = Patch("hole", Rect(6.7, 2.9, 7.3, 3.5), TerrainClass.MUD, 0.30, 0.005, 0.0, "hole")

OBSTACLES = (
    Obstacle("house", "gable", (12.5, 0.0), (4.0, 3.0), 2.6, TerrainClass.HOUSE, ridge_m=0.8),
    Obstacle("vehicle_body", "box", (7.2, -0.2), (4.2, 1.8), 0.9, TerrainClass.VEHICLE),
    Obstacle("vehicle_cabin", "box", (7.0, -0.2), (2.2, 1.7), 1.5, TerrainClass.VEHICLE),
    Obstacle("crate", "box", (5.0, 2.3), (0.5, 0.5), 0.5, TerrainClass.OBJECTS),
    Obstacle("cabinet", "box", (9.0, -2.2), (0.6, 0.4), 0.8, TerrainClass.OBJECTS),
    Obstacle("barrel", "cylinder", (15.0, -2.1), (0.3, 0.0), 0.9, TerrainClass.OBJECTS),
    Obstacle("bollard_box", "box", (16.3, -0.6), (0.4, 0.4), 0.6, TerrainClass.OBJECTS),
    Obstacle("hedge", "box", (0.25, 0.0), (0.4, 6.0), 1.1, TerrainClass.VEGETATION),
    Obstacle("tree", "dome", (3.9, 0.0), (1.0, 0.0), 3.0, TerrainClass.VEGETATION),
    Obstacle("bush_n1", "dome", (6.0, 5.8), (0.3, 0.0), 0.7, TerrainClass.VEGETATION),
    Obstacle("bush_n2", "dome", (11.5, 5.8), (0.3, 0.0), 0.8, TerrainClass.VEGETATION),
    Obstacle("bush_s1", "dome", (12.0, -5.8), (0.3, 0.0), 0.6, TerrainClass.VEGETATION),
)
#: Vegetation surface texture [m] (leaves are rough); other obstacles get ``OBSTACLE_ROUGHNESS_M``.
VEGETATION_ROUGHNESS_M = 0.03
OBSTACLE_ROUGHNESS_M = 0.002
WALKER = Walker((15.6, -2.2), (15.6, 2.2))
#: Off-track ground: a lawn; the track (within ``TRACK_HALF_WIDTH_M`` of the route) is asphalt.
LAWN_CLASS = TerrainClass.LOW_GRASS
LAWN_ROUGHNESS_M = 0.005
TRACK_HALF_WIDTH_M = 1.25
#: Lateral distance [m] over which a lane's height profile fades out beside the lane.
LANE_BLEND_M = 0.5
#: Correlation length [m] of the random roughness texture (standard deviation of its Gaussian blur).
TEXTURE_CORRELATION_M = 0.02
#: Stones and tufts: correlation length of the field that places them [m] and the share of area covered.
BLOB_CORRELATION_M = 0.03
BLOB_COVER = 0.3
#: Ruts: lateral offsets of the two tyre tracks from the lane centre line [m] and their width [m].
RUT_OFFSETS_M = (-0.35, 0.35)
RUT_WIDTH_M = 0.15
