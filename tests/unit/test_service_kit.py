"""The service kit's input checks and per-name bookkeeping (pure parts, no Zenoh)."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import InvalidInput
from common.messages import GridMap, Image, StereoPair
from common.settings import MessageLimits
from services.runtime import Streams, check_name, check_size

LIMITS = MessageLimits(max_pixels=100, max_cells=100, max_layers=2)


def image(h: int, w: int) -> Image:
    return Image(stamp_ns=1, frame_id="c", camera="front", rgb=np.zeros((h, w, 3), np.uint8), K=np.eye(3),
                 dist=np.zeros(5), T_odom_camera=np.eye(4))


def grid(n: int, layers: int = 1) -> GridMap:
    return GridMap(stamp_ns=1, frame_id="odom", resolution=0.1, origin=(0.0, 0.0), shape=(n, n), robot_xy=(0.0, 0.0),
                   seq=1, layers={f"l{i}": np.zeros((n, n), np.float32) for i in range(layers)})


def test_every_large_message_type_has_a_cap() -> None:
    check_size(image(10, 10), LIMITS)
    check_size(grid(10, 2), LIMITS)
    pair = StereoPair(stamp_ns=1, frame_id="c", camera="front", left=np.zeros((10, 11), np.uint8),
                      right=np.zeros((10, 11), np.uint8), K=np.eye(3), baseline_m=0.1, T_odom_camera=np.eye(4))
    for msg in (image(10, 11), grid(11), grid(10, 3), pair):
        with pytest.raises(InvalidInput) as e:
            check_size(msg, LIMITS)
        assert e.value.kind == "too_large"


@pytest.mark.parametrize("name", ["bad/name", "", "*", "a b", "@x", "**"])
def test_names_that_cannot_be_key_chunks_are_refused(name: str) -> None:
    with pytest.raises(InvalidInput) as e:
        check_name(name, "camera")
    assert e.value.kind == "name"
    assert check_name("front_left-2.a", "camera") == "front_left-2.a"


def test_streams_are_capped_and_silent_ones_expire() -> None:
    now = [0.0]
    s = Streams(0.5, clock=lambda: now[0], max_names=2, forget_after_s=10.0)
    for n in ("a", "b"):
        s.admit(n)
        s.seen(n)
    s.admit("a")  # known: always admitted
    with pytest.raises(InvalidInput) as e:
        s.admit("c")
    assert e.value.kind == "too_many_streams"
    now[0] = 5.0
    s.seen("a")
    now[0] = 12.0
    assert s.expire() == ["b"] and s.names() == ["a"]
    s.admit("c")  # room again
