"""The simulator's courses, selected by ``SimParams.course``.

``lanes`` is the first course (:mod:`services.sim.course`, built by :mod:`services.sim.terrain`); ``blocks``
the second, an independent seeded generator (:mod:`services.sim.courses.blocks`, rasterised by
:mod:`services.sim.courses.blocks_terrain`). :func:`services.sim.world.make_world` builds either.
"""

from __future__ import annotations

from typing import Literal

from services.sim import course as C
from services.sim.courses import blocks

CourseName = Literal["lanes", "blocks"]
#: Extent (x0, y0, x1, y1) [m, odom] of each course's ground-truth grid.
EXTENTS: dict[str, tuple[float, float, float, float]] = {"lanes": C.COURSE, "blocks": blocks.EXTENT}
