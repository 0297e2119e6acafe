"""Model slots: configuration, load-time checks, degraded fallback, ensembles and class order."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from common.classes import COLORS_RGB, N_CLASSES, NAMES
from common.errors import ConfigError, InvalidInput, ModelError
from services.segmenter.model import SegmentationModel
from services.segmenter.settings import ModelSpec, SegmenterParams, SegmenterSettings, Slots, SlotSpec
from services.segmenter.slots import SlotSet
from tools.segmentation import prototype

pytest.importorskip("onnx")

COLORS = np.asarray(COLORS_RGB, np.uint8)
PROTO = Path(prototype.DEFAULT_PATH)


def swatches(side: int = 16) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    ids = np.repeat(np.arange(N_CLASSES, dtype=np.uint8), side)[None, :].repeat(side, axis=0)
    return COLORS[ids], ids


def proto_spec(path: Path = PROTO, **kw: object) -> ModelSpec:
    fields: dict[str, object] = {"input_size": None, "mean": None, "std": None, **kw}
    return ModelSpec(path=path, **fields)  # type: ignore[arg-type]


def slot(*specs: ModelSpec) -> SlotSpec:
    return SlotSpec(models=specs)


def write_conv_model(path: Path, n_out: int) -> Path:
    from onnx import TensorProto, helper, numpy_helper

    w = numpy_helper.from_array(np.ones((n_out, 3, 1, 1), np.float32), "w")
    graph = helper.make_graph(
        [helper.make_node("Conv", ["x", "w"], ["y"], kernel_shape=[1, 1])], "wrong",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, "H", "W"])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, n_out, "H", "W"])], initializer=[w])
    path.write_bytes(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                                       ir_version=8).SerializeToString())
    return path


def test_every_slot_loads_and_a_shared_file_is_opened_once() -> None:
    s = SlotSet.load({"sparse": slot(proto_spec()), "moderate": slot(proto_spec(), proto_spec()),
                      "dense": slot(proto_spec())})
    assert s.problems == [] and s.available() == ["sparse", "moderate", "dense"]
    assert s.slots["sparse"][0] is s.slots["dense"][0] is s.slots["moderate"][1]


def test_ensemble_averages_probabilities() -> None:
    rgb, ids = swatches()
    s = SlotSet.load({"moderate": slot(proto_spec(), proto_spec())})
    r = s.predict("moderate", rgb)
    assert r.tier == "moderate" and r.models == ("prototype", "prototype")
    np.testing.assert_array_equal(r.classes, ids)
    single = SegmentationModel(PROTO).predict(rgb)
    np.testing.assert_allclose(r.confidence, single.confidence, rtol=1e-5)


def test_missing_file_degrades_to_the_nearest_tier_with_a_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.onnx"
    s = SlotSet.load({"sparse": slot(proto_spec()), "moderate": slot(proto_spec(missing)), "dense": None})
    assert s.available() == ["sparse"]
    text = " ".join(s.problems)
    assert str(missing) in text and "no such file" in text and "slot dense: no model configured" in text
    assert s.resolve("moderate") == "sparse" and s.resolve("dense") == "sparse"
    rgb, ids = swatches()
    r = s.predict("dense", rgb)
    assert r.tier == "sparse"
    np.testing.assert_array_equal(r.classes, ids)


def test_tie_falls_back_to_the_faster_tier() -> None:
    s = SlotSet.load({"sparse": slot(proto_spec()), "moderate": None, "dense": slot(proto_spec())})
    assert s.resolve("moderate") == "sparse" and s.resolve("dense") == "dense"
    s2 = SlotSet.load({"sparse": None, "moderate": None, "dense": slot(proto_spec())})
    assert s2.resolve("sparse") == "dense"


@pytest.mark.parametrize(("n_out", "expected"), [(5, "13 channels"), (3, "13 channels")])
def test_wrong_model_names_the_file_and_what_was_expected(tmp_path: Path, n_out: int, expected: str) -> None:
    bad = write_conv_model(tmp_path / "five.onnx", n_out)
    s = SlotSet.load({"sparse": slot(proto_spec()), "dense": slot(proto_spec(bad))})
    assert s.available() == ["sparse"]
    assert any(str(bad) in p and expected in p for p in s.problems), s.problems


def test_corrupt_file_degrades(tmp_path: Path) -> None:
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(b"not a protobuf at all")
    s = SlotSet.load({"sparse": slot(proto_spec(bad)), "dense": slot(proto_spec())})
    assert s.available() == ["dense"] and str(bad) in s.problems[0]


def test_no_usable_slot_raises_model_error_on_predict(tmp_path: Path) -> None:
    s = SlotSet.load({"sparse": slot(proto_spec(tmp_path / "x.onnx"))})
    assert s.available() == []
    with pytest.raises(ModelError, match="no usable model"):
        s.predict("sparse", swatches()[0])


def test_input_size_mismatch_with_a_fixed_model_is_an_error(tmp_path: Path) -> None:
    from onnx import TensorProto, helper

    m = prototype.build_model()
    m.graph.input[0].CopyFrom(helper.make_tensor_value_info("rgb", TensorProto.FLOAT, [1, 3, 32, 32]))
    fixed = tmp_path / "fixed.onnx"
    fixed.write_bytes(m.SerializeToString())
    s = SlotSet.load({"sparse": slot(proto_spec(fixed, input_size=(64, 64)))})
    assert "(64, 64)" in s.problems[0] and "(32, 32)" in s.problems[0]


def test_declared_class_order_reorders_the_output(tmp_path: Path) -> None:
    # A model whose channels are in reverse order, declared so: the same classes come out.
    m = prototype.build_model()
    from onnx import numpy_helper

    for init in m.graph.initializer:
        arr = numpy_helper.to_array(init)
        if init.name in ("prototype_weights", "prototype_bias"):
            init.CopyFrom(numpy_helper.from_array(arr[::-1].copy(), init.name))
    del m.metadata_props[:]
    p = tmp_path / "rev.onnx"
    p.write_bytes(m.SerializeToString())
    rgb, ids = swatches()
    good = SegmentationModel(p, classes=tuple(reversed(NAMES))).predict(rgb)
    np.testing.assert_array_equal(good.classes, ids)
    wrong = SegmentationModel(p).predict(rgb)
    assert not np.array_equal(wrong.classes, ids)


def test_class_order_must_be_a_permutation() -> None:
    with pytest.raises(ValueError, match="13 classes"):
        ModelSpec(path=PROTO, classes=("sky",) * 13)
    with pytest.raises(ConfigError):
        SegmentationModel(PROTO, classes=NAMES[:-1])


def test_bad_images_are_invalid_input() -> None:
    s = SlotSet.load({"sparse": slot(proto_spec())})
    for bad, kind in [(np.zeros((16, 16), np.uint8), "shape"), (np.zeros((16, 16, 3), np.float32), "dtype"),
                      (np.zeros((0, 16, 3), np.uint8), "empty"), (np.zeros((4, 4, 3), np.uint8), "size")]:
        with pytest.raises(InvalidInput) as e:
            s.predict("sparse", bad)
        assert e.value.kind == kind


def test_a_multi_scale_slot_averages_its_members_at_the_first_members_size() -> None:
    from services.segmenter.model import decide, fit, to_probabilities
    from services.segmenter.slots import resize_planes

    rgb, ids = swatches(24)  # 24 x 312 px, 24 px a class
    s = SlotSet.load({"dense": slot(proto_spec(input_size=(16, 208)), proto_spec(input_size=(48, 624)))})
    assert s.available() == ["dense"] and len(set(map(id, s.slots["dense"]))) == 2  # one file, two sessions
    r = s.predict("dense", rgb)
    a, b = (to_probabilities(m.scores(rgb), m.gives_probabilities) for m in s.slots["dense"])
    assert a.shape == (N_CLASSES, 16, 208) and b.shape == (N_CLASSES, 48, 624)
    # the large member resized (bilinear) to the small one's output, averaged, decided, fitted to the frame
    want_classes, want_conf = fit(*decide((a + resize_planes(b, (16, 208))) / 2, True), rgb.shape)
    np.testing.assert_array_equal(r.classes, want_classes)
    np.testing.assert_allclose(r.confidence, want_conf, rtol=1e-5)
    assert r.classes.shape == ids.shape and float(np.mean(r.classes == ids)) > 0.9
    # a bilinear resize keeps a constant plane constant and a sum of probabilities at one
    planes = np.full((N_CLASSES, 5, 7), 1 / N_CLASSES, np.float32)
    np.testing.assert_allclose(resize_planes(planes, (11, 3)).sum(0), 1.0, rtol=1e-5)


def test_default_slots_point_at_the_shipped_models() -> None:
    specs = SegmenterParams().resolved_slots()
    for tier, spec in specs.items():
        assert spec is not None, tier
        for m in spec.models:
            assert m.path.is_file(), m.path


def test_slots_from_env_and_from_json_and_toml_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TTA_SEGMENTER__SLOTS__DENSE", json.dumps({"models": [{"path": str(PROTO), "mean": None,
                                                                             "std": None}]}))
    env = SegmenterSettings().segmenter.resolved_slots()
    assert env["dense"] is not None and env["dense"].models[0].path == PROTO
    assert env["dense"].models[0].mean is None
    monkeypatch.delenv("TTA_SEGMENTER__SLOTS__DENSE")
    j = tmp_path / "slots.json"
    j.write_text(json.dumps({"sparse": {"models": [{"path": "prototype.onnx", "input_size": None}]},
                             "moderate": None, "dense": None}))
    got = SegmenterParams(slots_file=j).resolved_slots()
    assert got["sparse"] is not None and got["sparse"].models[0].path == PROTO and got["moderate"] is None
    t = tmp_path / "slots.toml"
    t.write_text('[[sparse.models]]\npath = "prototype.onnx"\ninput_size = [120, 160]\n')
    got = SegmenterParams(slots_file=t).resolved_slots()
    assert got["sparse"] is not None and got["sparse"].models[0].input_size == (120, 160)
    assert got["dense"] is not None  # not named in the file: the default
    bad = tmp_path / "bad.json"
    bad.write_text('{"sparse": {"models": []}}')
    with pytest.raises(ConfigError, match="bad.json"):
        SegmenterParams(slots_file=bad).resolved_slots()


def test_legacy_model_path_serves_every_tier() -> None:
    specs = SegmenterParams(model_path=PROTO).resolved_slots()
    assert {s.models[0].path for s in specs.values() if s is not None} == {PROTO}


def test_slots_model_is_frozen_and_strict() -> None:
    with pytest.raises(ValueError):
        Slots.model_validate({"sparse": {"models": [{"path": "x.onnx", "bogus": 1}]}})


def test_the_bench_runs_a_multi_scale_slot_at_its_scales() -> None:
    from tools.bench.segmenter import at_size

    one = Path("m.onnx")
    ms = slot(ModelSpec(path=one), ModelSpec(path=one, input_size=(184, 240)),
              ModelSpec(path=one, input_size=(360, 480)))
    plain = slot(ModelSpec(path=one, input_size=None))
    out = at_size({"dense": ms, "sparse": plain, "moderate": None}, (360, 640))
    assert out["moderate"] is None
    assert [m.input_size for m in out["sparse"].models] == [(360, 640)]  # type: ignore[union-attr]
    # the first member at the bench's size, the others at their scale of it, in multiples of 8
    assert [m.input_size for m in out["dense"].models] == [(360, 640), (272, 480), (544, 960)]  # type: ignore[union-attr]
