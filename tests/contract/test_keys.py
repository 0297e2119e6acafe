"""Key space of DESIGN.md section 4, checked with Zenoh's own key-expression algebra."""

from __future__ import annotations

import pytest
import zenoh

from common import keys


def test_concrete_keys_follow_the_design() -> None:
    assert keys.lidar("r1", "front") == "tta/r1/sensor/lidar/front"
    assert keys.camera_image("r1", "rear") == "tta/r1/sensor/camera/rear/image"
    assert keys.camera_stereo("r1", "rear") == "tta/r1/sensor/camera/rear/stereo"
    assert keys.odom("r1") == "tta/r1/odom"
    assert keys.semantic("r1", "front") == "tta/r1/semantic/front"
    assert keys.map_key("r1", "elevation") == "tta/r1/map/elevation"
    assert keys.map_key("r1", "fused") == "tta/r1/map/fused"
    assert keys.config("r1") == "tta/r1/config"
    assert keys.health("r1", "mapper") == "tta/r1/health/mapper"
    assert keys.alive("r1", "mapper") == "tta/r1/alive/mapper"


@pytest.mark.parametrize(("wild", "concrete", "included"), [
    (keys.all_lidars("r1"), keys.lidar("r1", "front"), True),
    (keys.all_lidars("r1"), keys.lidar("r2", "front"), False),
    (keys.all_camera_images("r1"), keys.camera_image("r1", "left"), True),
    (keys.all_camera_images("r1"), keys.camera_stereo("r1", "left"), False),
    (keys.all_semantic("r1"), keys.semantic("r1", "rear"), True),
    (keys.all_health("r1"), keys.health("r1", "fuser"), True),
    (keys.all_alive("r1"), keys.alive("r1", "segmenter"), True),
    (keys.all_health("r1"), keys.alive("r1", "segmenter"), False),
])
def test_wildcards_include_exactly_their_streams(wild: str, concrete: str, included: bool) -> None:
    assert zenoh.KeyExpr(wild).includes(zenoh.KeyExpr(concrete)) is included


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "x y", "@admin", "r$"])
def test_names_that_would_break_the_key_space_are_refused(bad: str) -> None:
    with pytest.raises(ValueError):
        keys.lidar("robot", bad)
    with pytest.raises(ValueError):
        keys.root(bad)


def test_every_key_is_a_valid_zenoh_key_expression() -> None:
    for k in (keys.lidar("r", "a"), keys.all_lidars("r"), keys.health("r", "mapper"), keys.map_key("r", "fused")):
        zenoh.KeyExpr(k)  # raises ZError if invalid
        assert not k.endswith("/")
