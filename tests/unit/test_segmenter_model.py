"""The prototype ONNX model and the onnxruntime wrapper: classification, interface checks, staleness."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from common.classes import COLORS_RGB, N_CLASSES
from common.errors import ConfigError, InvalidInput, ModelError
from services.segmenter.model import Prediction, SegmentationModel, decide
from tools.segmentation import prototype

pytest.importorskip("onnx")  # building models is a test-time dependency (the test extra)

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "models" / "prototype.onnx"
COLORS = np.asarray(COLORS_RGB, np.uint8)


@pytest.fixture(scope="module")
def model() -> SegmentationModel:
    return SegmentationModel(COMMITTED, intra_op_num_threads=2)


def swatches(side: int = 16) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """An image of 13 side x side squares, one per class colour, and its class ids."""
    ids = np.repeat(np.arange(N_CLASSES, dtype=np.uint8), side)[None, :].repeat(side, axis=0)
    return COLORS[ids], ids


def nearest_colour(rgb: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """Reference classifier in numpy: ids of the nearest class colour and the top-2 distance margin."""
    x = rgb.astype(np.float64) / 255.0
    c = COLORS.astype(np.float64) / 255.0
    d2 = np.sum((x[..., None, :] - c) ** 2, axis=-1)
    two = np.sort(d2, axis=-1)[..., :2]
    return np.argmin(d2, axis=-1).astype(np.uint8), two[..., 1] - two[..., 0]


def write_conv_model(path: Path, n_out: int) -> Path:
    """A float32 (1, 3, H, W) -> (1, n_out, H, W) 1x1-conv model."""
    from onnx import TensorProto, helper, numpy_helper

    w = numpy_helper.from_array(np.ones((n_out, 3, 1, 1), np.float32), "w")
    graph = helper.make_graph(
        [helper.make_node("Conv", ["x", "w"], ["y"], kernel_shape=[1, 1])], "wrong",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, "H", "W"])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, n_out, "H", "W"])],
        initializer=[w],
    )
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    path.write_bytes(m.SerializeToString())
    return path


def test_every_pure_class_colour_gets_its_class(model: SegmentationModel) -> None:
    rgb, ids = swatches()
    pred = model.predict(rgb)
    assert isinstance(pred, Prediction)
    assert pred.classes.dtype == np.uint8 and pred.classes.shape == ids.shape
    np.testing.assert_array_equal(pred.classes, ids)
    assert pred.confidence.min() > 0.99  # a pixel on its class colour is unambiguous


def test_noisy_colours_still_classify_to_their_class(model: SegmentationModel) -> None:
    rng = np.random.default_rng(20240613)
    rgb, ids = swatches(side=48)
    noise = rng.integers(-15, 16, size=rgb.shape)
    noisy = np.clip(rgb.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    pred = model.predict(noisy)
    assert np.mean(pred.classes == ids) > 0.99


def test_confidence_is_in_the_half_open_unit_interval(model: SegmentationModel) -> None:
    rgb = np.random.default_rng(1).integers(0, 256, size=(60, 80, 3), dtype=np.uint8)
    pred = model.predict(rgb)
    assert pred.confidence.dtype == np.float32 and pred.confidence.shape == (60, 80)
    assert np.all(pred.confidence > 0.0) and np.all(pred.confidence <= 1.0)
    assert pred.confidence.min() >= 1.0 / N_CLASSES - 1e-6  # the winner of 13 has at least 1/13
    assert pred.latency_ms > 0.0


def test_committed_model_is_what_the_builder_makes() -> None:
    """A stale models/prototype.onnx fails here: regenerate with `python -m tools.segmentation.prototype`."""
    assert COMMITTED.read_bytes() == prototype.build_model().SerializeToString()


def test_rebuilt_model_gives_the_same_outputs(tmp_path: Path, model: SegmentationModel) -> None:
    rebuilt = SegmentationModel(prototype.write(tmp_path / "p.onnx"))
    rgb = np.random.default_rng(2).integers(0, 256, size=(32, 40, 3), dtype=np.uint8)
    a, b = model.predict(rgb), rebuilt.predict(rgb)
    np.testing.assert_array_equal(a.classes, b.classes)
    np.testing.assert_array_equal(a.confidence, b.confidence)


def test_prototype_declares_its_classes_and_input_layout(model: SegmentationModel) -> None:
    assert model.metadata["tta.classes"].split(",")[8] == "asphalt_road"
    assert model.metadata["tta.input"] == "rgb01_nchw"
    assert model.input_size is None  # dynamic H and W


def test_onnxruntime_matches_a_numpy_nearest_colour_classifier(model: SegmentationModel) -> None:
    rgb = np.random.default_rng(3).integers(0, 256, size=(96, 128, 3), dtype=np.uint8)
    expected, margin = nearest_colour(rgb)
    got = model.predict(rgb).classes
    decided = margin > 1e-4  # float32 inference may break near-exact ties either way
    assert decided.mean() > 0.99
    np.testing.assert_array_equal(got[decided], expected[decided])


def test_prototype_weights_are_the_linear_form_of_nearest_colour() -> None:
    w, b = prototype.linear_classifier(temperature=1.0)
    c = COLORS.astype(np.float64) / 255.0
    np.testing.assert_allclose(w, 2 * c, rtol=1e-6)
    np.testing.assert_allclose(b, -np.sum(c**2, axis=1), rtol=1e-6)


def test_missing_file_is_a_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="no such file"):
        SegmentationModel(tmp_path / "absent.onnx")


def test_garbage_file_is_a_model_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a protobuf \x00\xff" * 10)
    with pytest.raises(ModelError, match="junk.onnx"):
        SegmentationModel(junk)


def test_wrong_number_of_output_channels_is_a_model_error(tmp_path: Path) -> None:
    path = write_conv_model(tmp_path / "five.onnx", n_out=5)
    with pytest.raises(ModelError, match=r"five\.onnx.*13 channels.*5"):
        SegmentationModel(path)


def test_logits_output_gets_softmax_confidence(tmp_path: Path) -> None:
    model = SegmentationModel(write_conv_model(tmp_path / "logits.onnx", n_out=N_CLASSES))
    pred = model.predict(np.full((8, 8, 3), 255, np.uint8))
    # all 13 logits equal: argmax is class 0, softmax gives each 1/13
    assert np.all(pred.classes == 0)
    np.testing.assert_allclose(pred.confidence, 1.0 / N_CLASSES, rtol=1e-5)


def test_decide_matches_argmax_and_softmax_for_logits_and_probabilities() -> None:
    rng = np.random.default_rng(5)
    logits = rng.normal(0, 3, (N_CLASSES, 20, 30)).astype(np.float32)
    logits[4, 0, :] = logits[2, 0, :] = 50.0  # ties go to the lower id, as np.argmax
    e = np.exp(logits - logits.max(axis=0))
    probs = (e / e.sum(axis=0)).astype(np.float32)
    for scores, flag in ((logits, False), (logits, None), (probs, True), (probs, None)):
        classes, conf = decide(scores, flag)
        np.testing.assert_array_equal(classes, np.argmax(logits, axis=0))
        np.testing.assert_allclose(conf, probs.max(axis=0), rtol=1e-5)
    assert (decide(logits)[0][0] == 2).all()


@pytest.mark.parametrize(
    ("image", "kind"),
    [
        (np.zeros((16, 16, 3), np.float32), "dtype"),
        (np.zeros((16, 16), np.uint8), "shape"),
        (np.zeros((16, 16, 4), np.uint8), "shape"),
        (np.zeros((0, 16, 3), np.uint8), "empty"),
        (np.zeros((4, 16, 3), np.uint8), "size"),
        ([[0, 0, 0]], "type"),
    ],
    ids=["float32", "grey", "rgba", "empty", "too-small", "list"],
)
def test_bad_images_are_invalid_input(model: SegmentationModel, image: object, kind: str) -> None:
    with pytest.raises(InvalidInput) as err:
        model.predict(image)  # type: ignore[arg-type]
    assert err.value.kind == kind


def test_fixed_size_model_is_fed_resized_and_answers_at_the_original_size(tmp_path: Path) -> None:
    fixed = prototype.build_model()
    for vi in (fixed.graph.input[0], fixed.graph.output[0]):
        dims = vi.type.tensor_type.shape.dim
        dims[2].dim_value, dims[3].dim_value = 32, 104
    path = tmp_path / "fixed.onnx"
    path.write_bytes(fixed.SerializeToString())
    model = SegmentationModel(path)
    assert model.input_size == (32, 104)
    rgb, ids = swatches(side=16)  # 16 x 208: up-sampled rows, down-sampled columns
    pred = model.predict(rgb)
    assert pred.classes.shape == ids.shape and pred.confidence.shape == ids.shape
    assert np.mean(pred.classes == ids) > 0.95  # only swatch borders may blur into a neighbour


def test_identity_normalisation_changes_nothing(model: SegmentationModel) -> None:
    rgb = np.random.default_rng(4).integers(0, 256, size=(24, 24, 3), dtype=np.uint8)
    same = SegmentationModel(COMMITTED, mean=(0.0, 0.0, 0.0), std=(1.0, 1.0, 1.0)).predict(rgb)
    np.testing.assert_array_equal(same.classes, model.predict(rgb).classes)


@pytest.mark.parametrize("kwargs", [{"intra_op_num_threads": 0}, {"std": (1.0, 0.0, 1.0)}, {"mean": (0.5,)}])
def test_bad_runtime_options_are_config_errors(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        SegmentationModel(COMMITTED, **kwargs)  # type: ignore[arg-type]
