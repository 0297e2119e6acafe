"""No single message stops a service: each trigger that once killed a worker thread is rejected, counted by
kind, and the next good message is processed (segmenter, mapper and fuser running together over Zenoh)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from common import keys
from common import layers as L
from common.classes import COLORS_RGB
from common.geometry import GridGeometry, translation
from common.kernels.features import compute_features
from common.messages import GridMap, Health, Image, PointCloud, StereoPair, encode, to_dict
from common.transport import MSGPACK
from services.mapper.service import Mapper
from services.mapper.settings import MapperSettings
from tests.conftest import wait_for, zenoh_settings
from tests.integration.fleet import Fleet, start_fleet

ROOT = Path(__file__).resolve().parents[2]
R = "robot"


@pytest.fixture
def fleet(client: Callable[[], zenoh.Session], router_endpoint: str, tmp_path: Path) -> Iterator[Fleet]:
    f = start_fleet(client, router_endpoint, tmp_path)
    yield f
    f.stop()


def cloud(z: float = 0.0) -> PointCloud:
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-1, 1, (5000, 2)), np.full(5000, z)].astype(np.float32)
    return PointCloud(stamp_ns=time.time_ns(), frame_id="odom", sensor="front", kind="lidar", points=pts,
                      T_odom_sensor=np.eye(4))


def image(camera: str = "front") -> Image:
    rgb = np.empty((48, 64, 3), np.uint8)
    rgb[:] = COLORS_RGB[8]
    return Image(stamp_ns=time.time_ns(), frame_id="cam", camera=camera, rgb=rgb, K=np.eye(3), dist=np.zeros(5),
                 T_odom_camera=translation(0.0, 0.0, 1.0))


def elevation(shape: tuple[int, int] = (40, 40), resolution: float = 0.1) -> GridMap:
    g = GridGeometry.centered((0.0, 0.0), (4.0, 4.0), 0.1)
    e = np.zeros(shape, np.float32)
    return GridMap(stamp_ns=time.time_ns(), frame_id="odom", resolution=resolution, origin=g.origin_xy_m,
                   shape=shape, robot_xy=(0.0, 0.0), seq=1, layers={L.ELEVATION: e, **compute_features(e, 0.1)})


def tampered(msg: PointCloud | GridMap | Image | Health, **fields: object) -> bytes:
    d = to_dict(msg)
    for path, v in fields.items():
        node = d
        *parents, leaf = path.split("__")
        for p in parents:
            node = node[p]
        node[leaf] = v
    return msgpack.packb(d, use_bin_type=True)


def pair(width: int) -> StereoPair:
    img = np.zeros((32, width), np.uint8)
    return StereoPair(stamp_ns=time.time_ns(), frame_id="cam", camera="front", left=img, right=img,
                      K=np.eye(3), baseline_m=0.12, T_odom_camera=np.eye(4))


def peer_health(**over: object) -> bytes:
    h = Health(stamp_ns=time.time_ns(), frame_id="", service="mapper", status="ok", sensors={}, counters={},
               config_version=1)
    return tampered(h, **over)


def test_each_single_message_trigger_is_rejected_and_the_service_goes_on(fleet: Fleet) -> None:
    m, s, f, put = fleet.mapper, fleet.segmenter, fleet.fuser, fleet.put
    lidar, cam = keys.lidar(R, "front"), keys.camera_image(R, "front")
    triggers: list[tuple[object, str, bytes, str]] = [
        (m, lidar, tampered(cloud(), points__shape=[True, 3]), "rejected.shape"),
        (m, lidar, tampered(cloud(), points__shape=[1 << 62, 1 << 62, 4]), "rejected.shape"),
        (m, keys.camera_stereo(R, "front"), encode(pair(64)), "rejected.too_small"),
        (m, lidar, tampered(cloud(), sensor="bad/name"), "rejected.name"),
        (f, keys.map_key(R, "elevation"), encode(elevation((2, 2))), "rejected.geometry"),
        (f, keys.map_key(R, "elevation"), encode(elevation(resolution=-1.0)), "rejected.geometry"),
        (s, cam, encode(image("bad/name")), "rejected.name"),
        (s, cam, encode(image("")), "rejected.name"),
        (s, cam, encode(image("*")), "rejected.name"),
        (f, keys.health(R, "mapper"), peer_health(counters={"x": "many"}), "rejected.type"),
        (f, keys.health(R, "mapper"), peer_health(sensors={"a": {"age_s": "old", "state": "ok"}}), "rejected.type"),
        (f, keys.health(R, "mapper"), b"\x81\xa6schema\xc4\x02\xff\xfe", "rejected.schema"),
        (f, keys.health(R, "segmenter"), peer_health(), "rejected.spoofed"),
    ]
    for svc, key, payload, counter in triggers:
        before = svc.counters.get(counter)  # type: ignore[attr-defined]

        def counted(svc: object = svc, key: str = key, payload: bytes = payload, c: str = counter,
                    b: int = before) -> bool:
            put(key, payload)  # again until seen: on a latest-wins key the service's own message may replace it
            return bool(svc.counters.get(c) > b)  # type: ignore[attr-defined]

        wait_for(counted, 20.0, interval_s=0.3, what=f"{counter} counted for {payload[:40]!r}")
    for svc in (m, s, f):
        assert svc.counters.get("rejected.internal") == 0
        assert all(t.is_alive() for t in svc._threads)
    # A good message afterwards is processed by each.
    put(lidar, encode(cloud(0.25)))
    wait_for(lambda: m.latest.get() is not None and np.nanmax(m.latest.get().layers[L.ELEVATION]) > 0.2, 10.0,
             what="the mapper's map after the bad messages")
    put(cam, encode(image()))
    wait_for(lambda: s.counters.get("published") > 0, 10.0, what="a semantic image")
    wait_for(lambda: f.fused.get() is not None, 10.0, what="a fused map")


def test_an_unexpected_error_is_counted_as_internal_and_the_worker_goes_on(fleet: Fleet,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    m, put = fleet.mapper, fleet.put
    calls = {"n": 0}
    real = m.builder.add

    def flaky(msg: object, now_s: float) -> object:
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("a bug met by one message")
        return real(msg, now_s)  # type: ignore[arg-type]

    monkeypatch.setattr(m.builder, "add", flaky)
    put(keys.lidar(R, "front"), encode(cloud(0.1)))
    wait_for(lambda: m.counters.get("rejected.internal.RuntimeError") == 1, 10.0, what="the internal error counted")
    put(keys.lidar(R, "front"), encode(cloud(0.2)))
    wait_for(lambda: m.latest.get() is not None, 10.0, what="the next cloud mapped")
    assert m.counters.get("rejected.internal") == 1


def test_per_name_state_is_bounded_and_a_spoofed_stream_expires(client: Callable[[], zenoh.Session],
                                                                 router_endpoint: str) -> None:
    """A flood of sensor names is cut at ``max_streams``; one spoofed LiDAR name, silent afterwards, no
    longer keeps the mapper degraded once ``forget_stream_after_s`` has passed."""
    m = Mapper(client(), MapperSettings(zenoh=zenoh_settings(router_endpoint), health_period_s=0.2,
                                        max_streams=3, forget_stream_after_s=1.0, stale_after_s=0.5))
    m.start()
    pub = client()
    try:
        spoofs = [encode(PointCloud(**{**cloud().__dict__, "sensor": f"spoof{i}"})) for i in range(10)]

        def flooded() -> bool:
            for i, payload in enumerate(spoofs):  # again until seen: the subscription may still be propagating
                pub.put(keys.lidar(R, f"spoof{i}"), payload, encoding=MSGPACK)
            return m.counters.get("rejected.too_many_streams") >= 7

        wait_for(flooded, 20.0, interval_s=0.3, what="names past the cap rejected")
        assert len(m.streams.names()) <= 3 and len(m.builder.source_bits) <= 3
        wait_for(lambda: m.status()[0] == "degraded", 10.0, what="the silent streams stale")
        good = cloud()

        def healthy_again() -> bool:
            pub.put(keys.lidar(R, "front"), encode(good), encoding=MSGPACK)
            return m.status() == ("ok", "") and m.streams.names() == ["lidar/front"]

        wait_for(healthy_again, 15.0, interval_s=0.2, what="the spoofed streams forgotten, the real one ok")
        assert m.counters.get("rejected.internal") == 0
    finally:
        m.stop()
