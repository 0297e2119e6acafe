"""The services' I/O-free cores: the mapper's MapBuilder, the segmenter's FrameSegmenter, the fuser's
Fusion, and the benchmark registry that times them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common import layers as L
from common.classes import COLORS_RGB, NAMES
from common.errors import InvalidInput
from common.geometry import R_BODY_OPTICAL, GridGeometry, rot_y, translation
from common.kernels.features import compute_features
from common.messages import GridMap, Image, Odometry, PointCloud, SemanticImage
from common.settings import SegmenterTunables, Tunables
from services.fuser.fusion import Fusion, check_elevation
from services.mapper.core import MAX_SOURCE_BIT, MapBuilder
from services.mapper.pipeline import Measurement
from services.mapper.settings import MapperParams
from services.segmenter.core import FrameSegmenter, load_slots
from services.segmenter.settings import SegmenterParams
from tools.bench import REGISTRY, get
from tools.bench.base import Benchmark

ROOT = Path(__file__).resolve().parents[2]
PROTO = ROOT / "models" / "prototype.onnx"


def flat_cloud(z: float = 0.0, n: int = 4000, stamp_ns: int = 1, sensor: str = "front") -> PointCloud:
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-1, 1, (n, 2)), np.full(n, z - 0.8)].astype(np.float32)  # sensor 0.8 m up
    return PointCloud(stamp_ns=stamp_ns, frame_id="lidar", sensor=sensor, kind="lidar", points=pts,
                      T_odom_sensor=translation(0.0, 0.0, 0.8))


def odom(x: float) -> Odometry:
    return Odometry(stamp_ns=1, frame_id="odom", T_odom_base=translation(x, 0.0, 0.0))


# --- mapper -------------------------------------------------------------------------------------
def test_odometry_moves_the_grid_and_grows_the_variance_with_distance() -> None:
    b = MapBuilder(MapperParams(motion_variance_m2_per_m=1e-3))
    b.odometry(odom(0.0), 0.0)
    b.add(flat_cloud(), 0.0)
    v0 = float(np.nanmax(b.map.var))
    assert b.odometry(odom(1.0), 1.0) is True  # 1 m: 20 cells, the grid follows
    assert b.robot_xy == (1.0, 0.0) and b.map.geom.center_xy_m[0] == pytest.approx(1.0)
    assert float(np.nanmax(b.map.var)) == pytest.approx(v0 + 1e-3, rel=1e-3)
    assert b.odometry(odom(1.01), 2.0) is False  # less than a cell


def test_source_bits_follow_first_arrival_and_share_the_last_bit() -> None:
    b = MapBuilder(MapperParams())
    bits = [b.source_bit(f"lidar/s{i}") for i in range(MAX_SOURCE_BIT + 5)]
    assert bits[:3] == [0, 1, 2] and bits[-1] == MAX_SOURCE_BIT and b.source_bit("lidar/s1") == 1


def test_snapshot_numbers_maps_and_carries_the_newest_stamp() -> None:
    b = MapBuilder(MapperParams())
    b.add(flat_cloud(stamp_ns=5), 0.0)
    b.add(flat_cloud(stamp_ns=3, sensor="rear"), 0.0)
    m1, m2 = b.snapshot(0.0), b.snapshot(0.0)
    assert (m1.seq, m2.seq) == (1, 2) and m1.stamp_ns == 5
    assert {L.ELEVATION, L.VARIANCE, L.SLOPE_DEG, L.STEP_M, L.ROUGHNESS_M} <= set(m1.layers)
    assert np.nanmax(np.abs(m1.layers[L.ELEVATION])) < 0.01


def test_camera_depth_is_skipped_when_depth_inputs_are_off() -> None:
    img = Image(stamp_ns=1, frame_id="cam", camera="front", rgb=np.zeros((4, 4, 3), np.uint8), K=np.eye(3),
                dist=np.zeros(5), T_odom_camera=np.eye(4))
    assert MapBuilder(MapperParams()).wants(img) and not MapBuilder(MapperParams(depth_inputs=False)).wants(img)
    assert MapBuilder(MapperParams(depth_inputs=False)).wants(PointCloud)
    assert MapBuilder(MapperParams()).add(img, 0.0) is None  # no depth channel: nothing to integrate


def test_a_measurement_without_a_known_origin_clears_nothing() -> None:
    b = MapBuilder(MapperParams())
    b.add(flat_cloud(z=0.5), 0.0)  # a raised surface
    high = np.isfinite(b.map.h).sum()
    ground = flat_cloud(z=-0.2)
    m = b.measure(ground)
    assert m is not None
    blind = Measurement(m.points, m.variance, None, "lidar")
    assert b.integrate(blind, "lidar/x", 2, 0.0).stats.cleared == 0
    assert np.isfinite(b.map.h).sum() >= high


def test_a_bad_pose_raises_a_typed_error_and_changes_nothing() -> None:
    b = MapBuilder(MapperParams())
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(InvalidInput):
        b.odometry(Odometry(stamp_ns=1, frame_id="odom", T_odom_base=T), 0.0)
    assert b.robot_xy == (0.0, 0.0) and b.base_xyz is None


# --- segmenter ----------------------------------------------------------------------------------
def coloured(name: str, camera: str, stamp: int = 1) -> Image:
    rgb = np.empty((60, 80, 3), np.uint8)
    rgb[:] = COLORS_RGB[NAMES.index(name)]
    return Image(stamp_ns=stamp, frame_id=f"camera_{camera}", camera=camera, rgb=rgb, K=np.eye(3), dist=np.zeros(5),
                 T_odom_camera=np.eye(4))


@pytest.fixture(scope="module")
def segmenter() -> FrameSegmenter:
    return FrameSegmenter(load_slots(SegmenterParams(model_path=PROTO)), SegmenterTunables(min_dwell_s=0.0))


def test_each_camera_has_its_own_density_switch(segmenter: FrameSegmenter) -> None:
    out = segmenter.segment(coloured("vegetation", "left"), 0.0)
    assert out.tier == "sparse" and out.density == 1.0 and out.camera == "left"
    assert segmenter.next_tier("left") == "dense"  # the first change is not held back
    assert segmenter.segment(coloured("asphalt_road", "right"), 0.0).density == 0.0
    assert segmenter.next_tier("right") == "sparse"
    assert segmenter.segment(coloured("vegetation", "left", 2), 1.0).tier == "dense"
    assert segmenter.tiers["dense"] >= 1 and segmenter.switch_count >= 1


def test_new_tunables_reach_every_camera(segmenter: FrameSegmenter) -> None:
    t = SegmenterTunables(min_dwell_s=123.0)
    segmenter.set_tunables(t)
    assert all(sw.tunables is t for sw in segmenter.switches.values())


def test_a_frame_that_fails_leaves_no_camera_state() -> None:
    seg = FrameSegmenter(load_slots(SegmenterParams(model_path=PROTO)))
    bad = Image(stamp_ns=1, frame_id="c", camera="broken", rgb=np.zeros((0, 4, 3), np.uint8), K=np.eye(3),
                dist=np.zeros(5), T_odom_camera=np.eye(4))
    with pytest.raises(InvalidInput):
        seg.segment(bad, 0.0)
    assert "broken" not in seg.switches and sum(seg.tiers.values()) == 0


# --- fuser --------------------------------------------------------------------------------------
GEOM = GridGeometry.centered((0.0, 0.0), (4.0, 4.0), 0.1)


def elevation() -> GridMap:
    elev = np.zeros(GEOM.shape, np.float32)
    return GridMap(stamp_ns=7, frame_id="odom", resolution=0.1, origin=GEOM.origin_xy_m, shape=GEOM.shape,
                   robot_xy=(0.0, 0.0), seq=1, layers={L.ELEVATION: elev, **compute_features(elev, 0.1)})


def semantic(stamp: int, cls: int = 8) -> SemanticImage:
    K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    return SemanticImage(stamp_ns=stamp, frame_id="camera_front", camera="front",
                         classes=np.full((120, 160), cls, np.uint8), K=K, dist=np.zeros(5),
                         T_odom_camera=translation(0.0, 0.0, 1.0) @ rot_y(np.radians(45)) @ R_BODY_OPTICAL,
                         model="test", tier="sparse", density=0.0, latency_ms=1.0)


def test_without_fresh_images_t_fused_is_t_geometric() -> None:
    f = Fusion(stale_after_s=0.5)
    f.add_semantic(semantic(1), t_recv_s=0.0)
    m = f.fuse(elevation(), Tunables(), now_s=10.0)  # the image is 10 s old
    assert np.isnan(m.layers[L.T_APPEARANCE]).all()
    np.testing.assert_array_equal(m.layers[L.T_FUSED], m.layers[L.T_GEOMETRIC])
    assert m.seq == 1 and m.stamp_ns == 7


def test_a_fresh_image_labels_the_cells_it_sees() -> None:
    f = Fusion(stale_after_s=0.5)
    f.add_semantic(semantic(1, cls=NAMES.index("asphalt_road")), t_recv_s=0.0)
    m = f.fuse(elevation(), Tunables(), now_s=0.1)
    seen = np.isfinite(m.layers[L.T_APPEARANCE])
    assert seen.sum() > 50 and np.all(m.layers[L.CLASS_ID][seen] == NAMES.index("asphalt_road"))
    assert f.fresh_semantics(0.1)[0].stamp_ns == 1 and f.fresh_semantics(0.7) == []


def test_fusion_checks_its_inputs() -> None:
    f = Fusion(stale_after_s=0.5)
    s = semantic(1)
    T = s.T_odom_camera.copy()
    T[:3, :3] *= 2.0
    with pytest.raises(InvalidInput):
        f.add_semantic(SemanticImage(**{**s.__dict__, "T_odom_camera": T}), 0.0)
    assert f.semantics == {}
    m = elevation()
    with pytest.raises(InvalidInput, match="lacks layers"):
        check_elevation(GridMap(**{**m.__dict__, "layers": {L.ELEVATION: m.layers[L.ELEVATION]}}))


# --- benchmarks ---------------------------------------------------------------------------------
def test_every_registered_benchmark_declares_its_figures_and_targets() -> None:
    for name, load in REGISTRY.items():
        b = load()
        assert b.name == name and b.figures and set(b.targets) <= set(b.figures)
    with pytest.raises(KeyError, match="known"):
        get("nope")


def test_a_benchmark_must_return_exactly_its_declared_figures() -> None:
    ok = Benchmark("x", "", {"a_ms": "a"}, {"a_ms": 1.0}, lambda quick: {"a_ms": 0.5})
    assert ok.measure() == {"a_ms": 0.5}
    with pytest.raises(RuntimeError, match="missing"):
        Benchmark("x", "", {"a_ms": "a", "b_ms": "b"}, {}, lambda quick: {"a_ms": 0.5}).measure()
    with pytest.raises(RuntimeError, match="undeclared"):
        Benchmark("x", "", {"a_ms": "a"}, {}, lambda quick: {"a_ms": 0.5, "c": 1.0}).measure()
    with pytest.raises(ValueError, match="undeclared"):
        Benchmark("x", "", {"a_ms": "a"}, {"b_ms": 1.0}, lambda quick: {})
