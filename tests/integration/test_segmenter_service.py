"""The segmenter over Zenoh (router in-process on loopback): a simulator frame in, a SemanticImage out;
bad images rejected and counted; missing/wrong models degrade instead of crashing."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from common import keys
from common.classes import density
from common.messages import Config, Health, Image, SemanticImage, decode, encode, to_dict
from common.settings import Tunables
from common.transport import MSGPACK, get_bytes
from services.segmenter.service import Segmenter
from services.segmenter.settings import ModelSpec, SegmenterParams, SegmenterSettings, Slots, SlotSpec
from tests.conftest import wait_for, zenoh_settings

ROOT = Path(__file__).resolve().parents[2]
PROTO = ROOT / "models" / "prototype.onnx"


def sim_frame(style: str) -> tuple[Image, np.ndarray]:
    """The data set's sample 0 in camera ``style`` as an Image, and its true class ids."""
    from services.sim.rig import Rig
    from services.sim.settings import SimParams
    from tools.datasets.sim import sample

    rig = Rig(SimParams(seed=0, camera={"style": style}))
    f = sample(rig, 0, 0)
    img = Image(stamp_ns=time.time_ns(), frame_id="front_optical", camera="front", rgb=f.rgb, K=rig.camera.K,
                dist=np.zeros(5), T_odom_camera=np.eye(4))
    return img, f.class_ids


@pytest.fixture(scope="module")
def frame() -> tuple[Image, np.ndarray]:
    """A flat-colour frame (the prototype segments it exactly)."""
    return sim_frame("flat")


@pytest.fixture(scope="module")
def photo_frame() -> tuple[Image, np.ndarray]:
    """A photometric frame (the simulator's default style, which the shipped networks were trained on; the
    nearest-colour prototype reads ~5 % of its pixels)."""
    return sim_frame("photometric")


def start(client: Callable[[], zenoh.Session], endpoint: str, params: SegmenterParams) -> Segmenter:
    seg = Segmenter(client(), SegmenterSettings(zenoh=zenoh_settings(endpoint), health_period_s=0.2,
                                                segmenter=params))
    seg.start()
    return seg


@pytest.fixture
def segmenter(client: Callable[[], zenoh.Session], router_endpoint: str) -> Iterator[Segmenter]:
    seg = start(client, router_endpoint, SegmenterParams())  # the shipped default slots
    yield seg
    seg.stop()


@pytest.fixture
def bus(client: Callable[[], zenoh.Session]) -> zenoh.Session:
    return client()


def collect(bus: zenoh.Session, key: str) -> tuple[list[bytes], zenoh.Subscriber]:
    got: list[bytes] = []
    sub = bus.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    return got, sub


def health(bus: zenoh.Session, service: str = "segmenter") -> Health:
    replies = get_bytes(bus, keys.health("robot", service), timeout_s=2.0)
    assert replies, "no health reply"
    return decode(replies[0][1], Health)


def test_segments_a_simulator_frame_end_to_end(segmenter: Segmenter, bus: zenoh.Session,
                                               photo_frame: tuple[Image, np.ndarray]) -> None:
    img, truth = photo_frame
    got, sub = collect(bus, keys.semantic("robot", "front"))
    time.sleep(0.3)
    bus.put(keys.camera_image("robot", "front"), encode(img), encoding=MSGPACK)
    wait_for(lambda: got, 20.0, what="a SemanticImage")
    out = decode(got[0], SemanticImage)
    assert out.classes.shape == truth.shape and out.camera == "front" and out.stamp_ns == img.stamp_ns
    assert out.tier == "sparse" and out.model == "denseaspp_mbv2.int8"  # every stream starts sparse
    assert out.density == pytest.approx(density(out.classes)) and out.latency_ms > 0
    assert float(np.mean(out.classes == truth)) > 0.8  # a trained model, not a stand-in
    np.testing.assert_array_equal(out.K, img.K)
    h = wait_for(lambda: (x := health(bus)).counters.get("published") and x, 5.0, what="published in health")
    assert h.status == "ok" and h.info is not None
    assert {"tier", "model", "density", "latency_ms", "slot_dense", "next_tier", "switches"} <= set(h.info)
    assert h.info["model"] == "denseaspp_mbv2.int8" and h.info["tier"] == "sparse"
    assert h.info["slot_moderate"] == "denseaspp_mbv2.int8+ddrnet23_slim.int8"
    # the dense slot runs the same two files at several sizes (a multi-scale slot), one name per member
    assert h.info["slot_dense"] == "+".join(["denseaspp_mbv2.int8", "ddrnet23_slim.int8"] * 2 + ["ddrnet23_slim.int8"])
    assert h.info["available"] == "sparse,moderate,dense"
    sub.undeclare()


def test_switch_follows_density_and_tunables(client: Callable[[], zenoh.Session], router_endpoint: str,
                                             bus: zenoh.Session, frame: tuple[Image, np.ndarray]) -> None:
    proto = SlotSpec(models=(ModelSpec(path=PROTO, input_size=None, mean=None, std=None),))
    seg = start(client, router_endpoint, SegmenterParams(slots=Slots(sparse=proto, moderate=proto, dense=proto)))
    try:
        img, _ = frame
        d = density(seg.slots.predict("sparse", img.rgb).classes)
        # Thresholds that put this frame's density in the dense tier, no dwell: the second frame runs dense.
        t = Tunables.model_validate({"segmenter": {"sparse_below": d / 3, "dense_above": d / 2, "hysteresis": 0.0,
                                                   "min_dwell_s": 0.0}})
        bus.put(keys.config("robot"), encode(Config(stamp_ns=time.time_ns(), frame_id="", version=7,
                                                    body=t.model_dump(mode="json"))), encoding=MSGPACK)
        wait_for(lambda: seg.config_version == 7, 5.0, what="config applied")
        got, sub = collect(bus, keys.semantic("robot", "front"))
        time.sleep(0.3)
        for _ in range(2):
            n = len(got)
            bus.put(keys.camera_image("robot", "front"), encode(img), encoding=MSGPACK)
            wait_for(lambda n=n: len(got) > n, 10.0, what="a SemanticImage")
        tiers = [decode(g, SemanticImage).tier for g in got]
        assert tiers == ["sparse", "dense"]
        sub.undeclare()
    finally:
        seg.stop()


def test_bad_images_are_rejected_and_counted(segmenter: Segmenter, bus: zenoh.Session,
                                             frame: tuple[Image, np.ndarray]) -> None:
    img, _ = frame
    key = keys.camera_image("robot", "front")
    good = to_dict(img)

    def with_rgb(arr: dict[str, object]) -> bytes:
        return msgpack.packb({**good, "rgb": arr})

    rgb = good["rgb"]
    assert isinstance(rgb, dict)
    bad = [
        b"\x93not msgpack at all",  # corrupt payload
        msgpack.packb({**good, "schema": "tta/PointCloud"}),  # wrong schema
        with_rgb({**rgb, "shape": [240, 320]}),  # wrong shape (and byte count)
        with_rgb({**rgb, "dtype": "<f4"}),  # wrong dtype
        with_rgb({"dtype": "|u1", "shape": [0, 0, 3], "data": b""}),  # empty
        with_rgb({**rgb, "data": rgb["data"][:-7]}),  # truncated data
    ]
    for payload in bad:
        bus.put(key, payload, encoding=MSGPACK)
        time.sleep(0.15)  # one at a time: the latest frame wins, so back-to-back puts would be dropped
    h = wait_for(lambda: (x := health(bus)).counters.get("rejected", 0) + x.counters.get("dropped", 0) >= len(bad)
                 and x, 10.0, what="all bad images counted")
    assert h.counters.get("published", 0) == 0
    assert h.counters["rejected"] >= len(bad) - h.counters.get("dropped", 0)
    assert sum(v for k, v in h.counters.items() if k.startswith("rejected.")) == h.counters["rejected"]
    bus.put(key, encode(img), encoding=MSGPACK)  # the service still works afterwards
    wait_for(lambda: health(bus).counters.get("published"), 20.0, what="a good frame published after bad ones")


def test_missing_and_wrong_models_degrade(client: Callable[[], zenoh.Session], router_endpoint: str,
                                          bus: zenoh.Session, tmp_path: Path, frame: tuple[Image, np.ndarray]) -> None:
    wrong = tmp_path / "wrong.onnx"
    wrong.write_bytes(b"garbage")
    proto = SlotSpec(models=(ModelSpec(path=PROTO, input_size=None, mean=None, std=None),))
    slots = Slots(sparse=SlotSpec(models=(ModelSpec(path=tmp_path / "missing.onnx"),)),
                  moderate=SlotSpec(models=(ModelSpec(path=wrong),)), dense=proto)
    seg = start(client, router_endpoint, SegmenterParams(slots=slots))
    try:
        got, sub = collect(bus, keys.semantic("robot", "front"))
        time.sleep(0.3)
        bus.put(keys.camera_image("robot", "front"), encode(frame[0]), encoding=MSGPACK)
        wait_for(lambda: got, 10.0, what="a SemanticImage from the remaining slot")
        out = decode(got[0], SemanticImage)
        assert out.tier == "dense" and out.model == "prototype"  # sparse and moderate fall back to dense
        h = health(bus)
        assert h.status == "degraded"
        assert "missing.onnx" in h.detail and "no such file" in h.detail and "wrong.onnx" in h.detail
        sub.undeclare()
    finally:
        seg.stop()


def test_no_usable_model_is_down_not_a_crash(client: Callable[[], zenoh.Session], router_endpoint: str,
                                             bus: zenoh.Session, tmp_path: Path,
                                             frame: tuple[Image, np.ndarray]) -> None:
    seg = start(client, router_endpoint, SegmenterParams(slots_file=tmp_path / "absent.toml"))
    try:
        bus.put(keys.camera_image("robot", "front"), encode(frame[0]), encoding=MSGPACK)
        h = wait_for(lambda: (x := health(bus)).counters.get("unsegmented") and x, 10.0, what="counted")
        assert h.status == "down" and "absent.toml" in h.detail
    finally:
        seg.stop()
