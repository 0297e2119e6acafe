"""Fuzzing the running services over Zenoh: thousands of generated malformed messages on every key a service
subscribes to (hypothesis, derandomised), then the same good drive as a run that never saw them.

- no worker stops: every service still processes a good message afterwards;
- every malformed message is rejected and counted by kind (never ``rejected.internal``);
- the maps published afterwards are bit-identical to those of a run without the bad messages (every
  layer but ``age_s``, which is wall-clock time by definition).

``TTA_FUZZ_EXAMPLES`` sets the number of messages per key (default 5000).
"""

from __future__ import annotations

import logging
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common import keys
from common import layers as L
from common.classes import COLORS_RGB
from common.errors import DecodeError
from common.geometry import translation
from common.messages import (
    Config,
    GridMap,
    Health,
    Image,
    Message,
    Odometry,
    PointCloud,
    SemanticImage,
    StereoPair,
    decode,
    encode,
    to_dict,
)
from common.settings import Tunables
from services.runtime import Service
from tests.contract.examples import examples
from tests.integration.fleet import Fleet, start_fleet

log = logging.getLogger(__name__)
pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
R = "robot"
N = int(os.environ.get("TTA_FUZZ_EXAMPLES", "5000"))
EX = examples()


# --- what is sent --------------------------------------------------------------------------------
#: Key family -> (the message type its subscriber decodes, the services that reject a bad one,
#: a key for example number i: distinct concrete keys where the key has a name chunk).
def families(fl: Fleet) -> dict[str, tuple[type[Message], list[Service], Callable[[int], str]]]:
    return {
        "odom": (Odometry, [fl.mapper], lambda i: keys.odom(R)),
        "lidar": (PointCloud, [fl.mapper], lambda i: keys.lidar(R, f"fz{i}")),
        "image": (Image, [fl.mapper, fl.segmenter], lambda i: keys.camera_image(R, f"fz{i}")),
        "stereo": (StereoPair, [fl.mapper], lambda i: keys.camera_stereo(R, f"fz{i}")),
        "config": (Config, [fl.segmenter], lambda i: keys.config(R)),
        "semantic": (SemanticImage, [fl.fuser], lambda i: keys.semantic(R, f"fz{i}")),
        "elevation": (GridMap, [fl.fuser], lambda i: keys.map_key(R, "elevation")),
        "health": (Health, [fl.fuser], lambda i: keys.health(R, f"fz{i}")),
    }


def rejected_at_decode(payload: bytes, cls: type[Message]) -> bool:
    """Whether the subscriber's first step already refuses ``payload`` (a Config body must also validate)."""
    try:
        msg = decode(payload, cls)
    except DecodeError:
        return True
    if isinstance(msg, Config):
        try:
            Tunables.model_validate(msg.body)
        except ValueError:
            return True
    return False


scalars = (st.none() | st.booleans() | st.integers(-(2**63), 2**63 - 1) | st.floats() | st.text(max_size=8)
           | st.binary(max_size=16))
values = st.recursive(scalars, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                                                                                 max_size=4), max_leaves=8)


def _pack(d: Any) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def mutated(cls: type[Message]) -> st.SearchStrategy[bytes]:
    """A valid example of ``cls`` with one field dropped, replaced by any value, or its array's dtype,
    shape or bytes broken; or arbitrary bytes; kept only when the subscriber must refuse it."""
    base = to_dict(EX[cls.SCHEMA])
    fields = sorted(base)
    arrays = sorted(k for k, v in base.items() if isinstance(v, dict) and "dtype" in v)

    def drop(k: str) -> bytes:
        return _pack({f: v for f, v in base.items() if f != k})

    def replace(k: str, v: Any) -> bytes:
        return _pack({**base, k: v})

    def array(k: str, how: str, n: int) -> bytes:
        a = dict(base[k])
        if how == "dtype":
            a["dtype"] = ["<c16", ">f4", "O", "", "<f4<"][n % 5]
        elif how == "shape":
            a["shape"] = [[True, 3], [-1], [1 << 40, 1 << 40], [*a["shape"], 2], [a["shape"][0] + 1, *a["shape"][1:]]][
                n % 5]
        else:
            a["data"] = a["data"][: max(0, len(a["data"]) - 1 - n % 7)]
        return _pack({**base, k: a})

    strategies = [st.binary(max_size=64), st.sampled_from(fields).map(drop),
                  st.builds(replace, st.sampled_from(fields), values)]
    if arrays:
        strategies.append(st.builds(array, st.sampled_from(arrays), st.sampled_from(["dtype", "shape", "data"]),
                                    st.integers(0, 100)))
    return st.one_of(*strategies).filter(lambda b: rejected_at_decode(b, cls))


def deliver(fl: Fleet, key: str, payload: bytes, services: list[Service], timeout_s: float = 30.0) -> None:
    """Put one message and wait until every subscribing service has rejected it (sent again every second: on a
    latest-wins key another publisher's message may replace it before it is taken)."""
    before = [s.counters.get("rejected") for s in services]
    deadline = time.monotonic() + timeout_s
    next_put = 0.0
    while any(s.counters.get("rejected") <= b for s, b in zip(services, before, strict=True)):
        now = time.monotonic()
        if now > deadline:
            raise AssertionError(f"{payload[:60]!r} on {key} was not rejected within {timeout_s} s")
        if now >= next_put:
            fl.put(key, payload)
            next_put = now + 1.0
        time.sleep(0.0002)


def rejections(svc: Service) -> Counter[str]:
    c = svc.counters.snapshot()
    return Counter({k: v for k, v in c.items() if k.startswith("rejected.")})


# --- the good drive --------------------------------------------------------------------------------
def good_drive() -> list[tuple[str, bytes]]:
    """Odometry and three clouds at known stamps: a map with a step, moved once (geometry only, so every
    layer but age_s is deterministic)."""
    out: list[tuple[str, bytes]] = []
    rng = np.random.default_rng(7)
    for k, (x, z) in enumerate(((0.0, 0.0), (0.3, 0.12), (1.2, 0.05))):
        odom = Odometry(stamp_ns=1000 + k, frame_id="odom", T_odom_base=translation(x, 0, 0))
        out.append((keys.odom(R), encode(odom)))
        xy = rng.uniform(-2.0, 2.0, (8000, 2))
        pts = np.c_[xy, np.where(xy[:, 0] > 0.5, z, 0.0) - 0.8].astype(np.float32)
        out.append((keys.lidar(R, "front"), encode(PointCloud(
            stamp_ns=2000 + k, frame_id="lidar", sensor="front", kind="lidar", points=pts,
            T_odom_sensor=translation(x, 0.0, 0.8)))))
    return out


def drive(fl: Fleet, msgs: list[tuple[str, bytes]]) -> tuple[GridMap, GridMap]:
    """Send the drive one message at a time, each one waited for; the maps it leaves."""
    for key, payload in msgs:
        m_pub, f_pub = fl.mapper.counters.get("published"), fl.fuser.counters.get("published")
        recv = fl.mapper.counters.get("received")
        fl.put(key, payload)
        deadline = time.monotonic() + 30.0
        if key == keys.odom(R):
            while fl.mapper.counters.get("received") <= recv:
                assert time.monotonic() < deadline, "odometry not taken"
                time.sleep(0.001)
            continue
        while fl.mapper.counters.get("published") <= m_pub or fl.fuser.counters.get("published") <= f_pub:
            assert time.monotonic() < deadline, "cloud not mapped and fused"
            time.sleep(0.001)
    m, f = fl.mapper.latest.get(), fl.fuser.fused.get()
    assert m is not None and f is not None
    return m, f


def same_map(a: GridMap, b: GridMap) -> None:
    assert (a.stamp_ns, a.seq, a.shape, a.origin, a.resolution, a.robot_xy) == (b.stamp_ns, b.seq, b.shape, b.origin,
                                                                             b.resolution, b.robot_xy)
    assert sorted(a.layers) == sorted(b.layers)
    for name in a.layers:
        if name == L.AGE_S:
            continue
        x, y = a.layers[name], b.layers[name]
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), f"layer {name} differs"


def fuzz(fl: Fleet, cls: type[Message], services: list[Service], key_of: Callable[[int], str],
         sent: Counter[str]) -> None:
    """``N`` generated malformed messages of ``cls``, each delivered and waited for."""
    count = iter(range(1 << 30))

    @settings(max_examples=N, derandomize=True, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(payload=mutated(cls))
    def send(payload: bytes) -> None:
        deliver(fl, key_of(next(count)), payload, services)
        for s in services:
            sent[s.name] += 1

    send()


def _dir(p: Path) -> Path:
    p.mkdir(parents=True, exist_ok=True)
    return p


@pytest.fixture
def endpoints(client: Callable[[], zenoh.Session], router_endpoint: str) -> Iterator[tuple[Callable[[], zenoh.Session],
                                                                                          str]]:
    yield client, router_endpoint


def test_malformed_messages_on_every_key_change_nothing(endpoints: tuple[Callable[[], zenoh.Session], str],
                                                        tmp_path: Path) -> None:
    client, endpoint = endpoints
    ref = start_fleet(client, endpoint, _dir(tmp_path / "a"), health_period_s=0.5)
    try:
        ref_maps = drive(ref, good_drive())
    finally:
        ref.stop()

    fl = start_fleet(client, endpoint, _dir(tmp_path / "b"), health_period_s=0.5)
    try:
        sent: Counter[str] = Counter()
        for family, (cls, services, key_of) in families(fl).items():
            t0 = time.monotonic()
            fuzz(fl, cls, services, key_of, sent)
            log.info("%s: %d malformed messages in %.1f s", family, N, time.monotonic() - t0)
        for svc in (fl.mapper, fl.segmenter, fl.fuser):
            by_kind = rejections(svc)
            log.info("%s rejected by kind: %s", svc.name, dict(sorted(by_kind.items())))
            assert by_kind["rejected.internal"] == 0, by_kind
            assert sum(v for k, v in by_kind.items() if k.count(".") == 1) >= sent[svc.name] >= N, (svc.name, by_kind)
            assert all(t.is_alive() for t in svc._threads)
        assert fl.mapper.counters.get("published") == 0 and fl.fuser.counters.get("published") == 0
        maps = drive(fl, good_drive())
        same_map(ref_maps[0], maps[0])
        same_map(ref_maps[1], maps[1])
        rgb = np.empty((48, 64, 3), np.uint8)
        rgb[:] = COLORS_RGB[8]
        good = Image(stamp_ns=5, frame_id="cam", camera="front", rgb=rgb, K=np.eye(3), dist=np.zeros(5),
                     T_odom_camera=translation(0.0, 0.0, 1.0))
        before = fl.segmenter.counters.get("published")
        fl.put(keys.camera_image(R, "front"), encode(good))
        deadline = time.monotonic() + 30.0
        while fl.segmenter.counters.get("published") <= before:
            assert time.monotonic() < deadline, "the segmenter did not segment a good image after the fuzzing"
            time.sleep(0.01)
    finally:
        fl.stop()
