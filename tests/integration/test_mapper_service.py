"""The mapper over Zenoh: clouds and depth images in, ``map/elevation`` out, bad input refused."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import msgpack
import numpy as np
import pytest
import zenoh

from common import keys
from common import layers as L
from common.geometry import R_BODY_OPTICAL, rot_y, translation
from common.gridmap import geometry_of
from common.messages import GridMap, Health, Image, Odometry, PointCloud, decode, encode, to_dict
from common.transport import MSGPACK, alive_keys, get_bytes
from services.mapper.service import Mapper
from services.mapper.settings import MapperParams, MapperSettings
from tests.conftest import wait_for, zenoh_settings


def plane(z: float, half: float = 1.0, n: int = 20000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-half, half, (n, 2))
    return np.c_[xy, np.full(n, z)].astype(np.float32)


def cloud(points: np.ndarray, T: np.ndarray | None = None) -> PointCloud:
    return PointCloud(stamp_ns=time.time_ns(), frame_id="odom", sensor="front", kind="lidar",
                      points=points, T_odom_sensor=np.eye(4) if T is None else T)


@pytest.fixture
def mapper(client: Callable[[], zenoh.Session], router_endpoint: str) -> Iterator[Mapper]:
    settings = MapperSettings(zenoh=zenoh_settings(router_endpoint), health_period_s=0.2,
                              mapper=MapperParams(max_points=50_000))
    m = Mapper(client(), settings)
    m.start()
    yield m
    m.stop()


@pytest.fixture
def put(client: Callable[[], zenoh.Session]) -> Callable[[str, bytes], None]:
    s = client()
    return lambda key, payload: s.put(key, payload, encoding=MSGPACK)


def latest(s: zenoh.Session) -> GridMap | None:
    r = get_bytes(s, keys.map_key("robot", "elevation"), 2.0)
    return decode(r[0][1], GridMap) if r else None


def cell(m: GridMap, x: float, y: float, layer: str = L.ELEVATION) -> float:
    ix, iy = geometry_of(m).index_of(np.array([x, y]))
    return float(m.layers[layer][int(ix), int(iy)])


def test_cloud_changes_the_map_at_its_cells(mapper: Mapper, put: Callable[[str, bytes], None],
                                            client: Callable[[], zenoh.Session]) -> None:
    s = client()
    put(keys.lidar("robot", "front"), encode(cloud(plane(0.3))))
    m = wait_for(lambda: latest(s), 5.0, what="an elevation map")
    assert cell(m, 0.5, -0.5) == pytest.approx(0.3, abs=1e-5)
    assert np.isnan(cell(m, 3.5, -0.5))  # unobserved cells stay unknown
    assert cell(m, 0.5, -0.5, L.SLOPE_DEG) == pytest.approx(0.0, abs=1e-3)
    assert set(L.ELEVATION_MAP) <= set(m.layers)
    assert m.shape == (200, 200) and m.resolution == 0.05
    h = decode(get_bytes(s, keys.health("robot", "mapper"), 2.0)[0][1], Health)
    assert h.sensors["lidar/front"]["state"] == "ok" and h.counters["points"] == 20000
    assert keys.alive("robot", "mapper") in alive_keys(s, keys.all_alive("robot"))


def test_depth_image_is_a_range_source(mapper: Mapper, put: Callable[[str, bytes], None],
                                       client: Callable[[], zenoh.Session]) -> None:
    s = client()
    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    T = translation(0, 0, 1.0) @ rot_y(np.pi / 2) @ R_BODY_OPTICAL  # 1 m up, looking straight down
    img = Image(stamp_ns=time.time_ns(), frame_id="camera_front", camera="front",
                rgb=np.zeros((60, 80, 3), np.uint8), K=K, dist=np.zeros(5), T_odom_camera=T,
                depth=np.full((60, 80), 1.0, np.float32))
    put(keys.camera_image("robot", "front"), encode(img))
    m = wait_for(lambda: latest(s), 5.0, what="an elevation map from depth")
    assert cell(m, 0.0, 0.0) == pytest.approx(0.0, abs=1e-4)
    assert m.layers[L.SOURCES][np.isfinite(m.layers[L.ELEVATION])].max() >= 1


def test_map_follows_the_robot(mapper: Mapper, put: Callable[[str, bytes], None],
                               client: Callable[[], zenoh.Session]) -> None:
    s = client()
    put(keys.lidar("robot", "front"), encode(cloud(plane(0.2, 0.5))))
    m0 = wait_for(lambda: latest(s), 5.0)
    T = translation(1.0, 0.5, 0.0)
    put(keys.odom("robot"), encode(Odometry(stamp_ns=time.time_ns(), frame_id="odom", T_odom_base=T)))
    put(keys.lidar("robot", "front"), encode(cloud(plane(0.2, 0.5) + np.float32([3.0, 0.0, 0.0]))))
    m1 = wait_for(lambda: (lambda m: m if m and m.robot_xy == (1.0, 0.5) and m.seq > m0.seq else None)(latest(s)),
                  5.0, what="a re-centred map")
    assert m1.origin == pytest.approx((m0.origin[0] + 1.0, m0.origin[1] + 0.5))
    assert cell(m1, 0.0, 0.0) == pytest.approx(0.2, abs=1e-5)  # the old patch kept in the overlap
    assert cell(m1, 3.0, 0.0) == pytest.approx(0.2, abs=1e-5)


def bad_clouds() -> dict[str, bytes]:
    good = to_dict(cloud(plane(0.3, n=100)))
    nan_pts = plane(0.3, n=100)
    nan_pts[3, 2] = np.nan
    inf_pts = plane(0.3, n=100)
    inf_pts[0, 0] = np.inf
    skew = np.eye(4)
    skew[0, 1] = 0.5
    nan_pose = np.eye(4)
    nan_pose[0, 3] = np.nan
    f8 = dict(good, points={"dtype": "<f8", "shape": [100, 3], "data": plane(0.3, n=100).astype("<f8").tobytes()})
    shape4 = dict(good, points={"dtype": "<f4", "shape": [75, 4], "data": good["points"]["data"]})
    return {
        "nan point": encode(cloud(nan_pts)),
        "inf point": encode(cloud(inf_pts)),
        "empty cloud": encode(cloud(np.empty((0, 3), np.float32))),
        "non-rigid pose": encode(cloud(plane(0.3, n=100), skew)),
        "nan pose": encode(cloud(plane(0.3, n=100), nan_pose)),
        "float64 points": msgpack.packb(f8, use_bin_type=True),
        "(N, 4) points": msgpack.packb(shape4, use_bin_type=True),
        "too many points": encode(cloud(plane(0.3, n=60_000))),
        "garbage": b"\x00\x01garbage",
    }


def test_bad_clouds_are_rejected_counted_and_change_nothing(mapper: Mapper, put: Callable[[str, bytes], None],
                                                            client: Callable[[], zenoh.Session]) -> None:
    s = client()
    put(keys.lidar("robot", "front"), encode(cloud(plane(0.3))))
    m0 = wait_for(lambda: latest(s), 5.0)
    bad = bad_clouds()
    for i, payload in enumerate(bad.values()):  # one key each: an inbox keeps the latest sample per key
        put(keys.lidar("robot", f"bad{i}"), payload)
    wait_for(lambda: mapper.counters.get("rejected") >= len(bad), 5.0, what="all rejections counted")
    m1 = latest(s)
    assert m1 is not None and m1.seq == m0.seq
    assert np.array_equal(m1.layers[L.ELEVATION], m0.layers[L.ELEVATION], equal_nan=True)
    kinds = {k for k in mapper.counters.snapshot() if k.startswith("rejected.")}
    assert {"rejected.nonfinite", "rejected.empty", "rejected.pose", "rejected.dtype", "rejected.shape",
            "rejected.too_large", "rejected.msgpack"} <= kinds


def test_stereo_pair_is_matched_into_the_map(mapper: Mapper, put: Callable[[str, bytes], None],
                                             client: Callable[[], zenoh.Session]) -> None:
    import cv2

    from common.messages import StereoPair

    s = client()
    rng = np.random.default_rng(5)
    left = cv2.GaussianBlur(rng.integers(0, 256, (120, 160), dtype=np.uint8), (3, 3), 0)
    d = 24  # px: f B / Z = 200 * 0.12 / 1.0
    right = np.roll(left, -d, axis=1)
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    T = translation(0.5, 0.0, 1.0) @ rot_y(np.pi / 2) @ R_BODY_OPTICAL  # 1 m over (0.5, 0), looking down
    pair = StereoPair(stamp_ns=time.time_ns(), frame_id="camera_front", camera="front", left=left, right=right,
                      K=K, baseline_m=0.12, T_odom_camera=T)
    put(keys.camera_stereo("robot", "front"), encode(pair))
    m = wait_for(lambda: latest(s), 10.0, what="an elevation map from a stereo pair")
    assert cell(m, 0.5, 0.0) == pytest.approx(0.0, abs=0.02)
    h = decode(get_bytes(s, keys.health("robot", "mapper"), 2.0)[0][1], Health)
    assert "stereo/front" in h.sensors
