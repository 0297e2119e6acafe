"""The 13 terrain classes: ids, colour coding (the paper's Table 1), default scores and density set."""

from __future__ import annotations

from collections.abc import Mapping
from enum import IntEnum
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray


class TerrainClass(IntEnum):
    """Class ids as they travel in ``SemanticImage.classes`` (255 = unknown)."""

    SKY = 0
    VEGETATION = 1
    OBJECTS = 2
    PERSON = 3
    PAVEMENT = 4
    VEHICLE = 5
    MUD = 6
    HOUSE = 7
    ASPHALT_ROAD = 8
    SMOOTH_ROAD = 9
    ROUGH_ROAD = 10
    VERY_ROUGH_ROAD = 11
    LOW_GRASS = 12


N_CLASSES: Final = 13
UNKNOWN: Final = 255

#: Snake-case names, used in settings (``class_scores.asphalt_road``) and docs.
NAMES: Final[tuple[str, ...]] = tuple(c.name.lower() for c in TerrainClass)

#: Colour coding of label images, (red, green, blue) per class id.
COLORS_RGB: Final[tuple[tuple[int, int, int], ...]] = (
    (0, 0, 255),  # sky
    (0, 245, 196),  # vegetation
    (255, 0, 0),  # objects
    (126, 47, 142),  # person
    (162, 20, 47),  # pavement
    (255, 0, 255),  # vehicle
    (255, 26, 185),  # mud
    (128, 128, 128),  # house
    (217, 83, 25),  # asphalt road
    (255, 255, 17),  # smooth road
    (246, 158, 220),  # rough road
    (246, 18, 97),  # very rough road
    (100, 212, 19),  # low traversable grass
)

#: Default appearance scores T_a per class (DESIGN.md section 1; house is not given by the paper, 0 is safe).
DEFAULT_SCORES: Final[dict[str, float]] = {
    "sky": 0.0,
    "vegetation": 0.05,
    "objects": 0.0,
    "person": 0.05,
    "pavement": 0.0,
    "vehicle": 0.05,
    "mud": 0.2,
    "house": 0.0,
    "asphalt_road": 1.0,
    "smooth_road": 0.9,
    "rough_road": 0.7,
    "very_rough_road": 0.4,
    "low_grass": 0.5,
}

def by_class(table: Mapping[str, float], dtype: type[np.floating[Any]] = np.float32) -> NDArray[Any]:
    """A per-class table keyed by class name -> an array indexed by class id (0-12).

    :raises ValueError: a class is missing or a key is not a class name.
    """
    missing, unknown = set(NAMES) - set(table), set(table) - set(NAMES)
    if missing or unknown:
        raise ValueError(f"class table: missing {sorted(missing)}, unknown {sorted(unknown)}")
    return np.array([table[n] for n in NAMES], dtype)


#: Classes that count towards scene density for the segmenter's model switch.
DENSE: Final = frozenset(
    {TerrainClass.VEGETATION, TerrainClass.OBJECTS, TerrainClass.PERSON, TerrainClass.VEHICLE,
     TerrainClass.MUD, TerrainClass.HOUSE}
)


def palette() -> NDArray[np.uint8]:
    """(256, 3) uint8 lookup table from class id to RGB; unknown (255) and unused ids are black."""
    lut = np.zeros((256, 3), np.uint8)
    lut[:N_CLASSES] = np.asarray(COLORS_RGB, np.uint8)
    return lut


def colorize(classes: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Class-id image (H, W) -> colour-coded RGB image (H, W, 3)."""
    return palette()[classes]


def labels_from_colors(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Colour-coded label image (H, W, 3) -> class ids (H, W); colours not in the table give 255."""
    code = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
    out = np.full(code.shape, UNKNOWN, np.uint8)
    for cid, (r, g, b) in enumerate(COLORS_RGB):
        out[code == ((r << 16) | (g << 8) | b)] = cid
    return out


def density(classes: NDArray[np.uint8]) -> float:
    """Share of known pixels whose class is in :data:`DENSE`, in [0, 1]; 0 for an image with none known."""
    known = classes != UNKNOWN
    n = int(np.count_nonzero(known))
    if n == 0:
        return 0.0
    dense = np.isin(classes, np.fromiter(DENSE, np.uint8))
    return float(np.count_nonzero(dense & known)) / n
