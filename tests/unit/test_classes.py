"""The 13 classes: colour table (the paper's Table 1), label conversion, density."""

from __future__ import annotations

import numpy as np
import pytest

from common.classes import (
    COLORS_RGB,
    DENSE,
    NAMES,
    UNKNOWN,
    TerrainClass,
    colorize,
    density,
    labels_from_colors,
)


def test_colour_table_is_the_papers() -> None:
    assert len(NAMES) == len(COLORS_RGB) == 13
    assert COLORS_RGB[TerrainClass.SKY] == (0, 0, 255)
    assert COLORS_RGB[TerrainClass.ASPHALT_ROAD] == (217, 83, 25)
    assert COLORS_RGB[TerrainClass.LOW_GRASS] == (100, 212, 19)
    assert len(set(COLORS_RGB)) == 13


def test_colour_coding_round_trips() -> None:
    ids = (np.arange(14 * 3) % 14).reshape(14, 3).astype(np.uint8)
    ids[ids == 13] = UNKNOWN
    assert np.array_equal(labels_from_colors(colorize(ids)), ids)


def test_unlisted_colour_is_unknown() -> None:
    assert labels_from_colors(np.array([[[1, 2, 3]]], np.uint8))[0, 0] == UNKNOWN


def test_density_counts_dense_classes_over_known_pixels() -> None:
    img = np.full((10, 10), TerrainClass.ASPHALT_ROAD, np.uint8)
    img[:3] = TerrainClass.VEGETATION  # 30 dense pixels
    img[3, :5] = TerrainClass.HOUSE  # 5 more
    img[9] = UNKNOWN  # 10 unknown, not counted
    assert density(img) == 35 / 90
    assert density(np.full((4, 4), UNKNOWN, np.uint8)) == 0.0
    assert {TerrainClass(c).name for c in DENSE} == {"VEGETATION", "OBJECTS", "PERSON", "VEHICLE", "MUD", "HOUSE"}


def test_class_tables_keyed_by_name_become_id_indexed_arrays() -> None:
    from common.classes import NAMES, by_class

    table = {n: float(i) for i, n in enumerate(reversed(NAMES))}
    a = by_class(table)
    assert a.dtype == np.float32 and a.shape == (13,) and a[0] == 12.0 and a[12] == 0.0
    with pytest.raises(ValueError, match="missing"):
        by_class({n: 0.0 for n in NAMES[:-1]})
    with pytest.raises(ValueError, match="unknown"):
        by_class({**table, "lava": 0.0})
