"""Builds the segmenter's first model: a nearest-colour (prototype) classifier as a real ONNX file.

Each of the 13 classes is represented by its colour ``c_k`` from :data:`common.classes.COLORS_RGB`,
scaled to [0, 1]. The pixel ``x`` (RGB in [0, 1]) goes to the nearest colour, and
``argmin_k |x - c_k|^2 = argmax_k (2 c_k . x - |c_k|^2)``, so the classifier is exactly linear:
one 1x1 Conv with weights ``2 c_k / T`` and bias ``-|c_k|^2 / T``, then a softmax over channels.
The temperature ``T`` (in squared unit-colour distance) only shapes the confidence: a pixel on a
class colour gets ~0.9998, a pixel halfway between two class colours 0.5.

``onnx`` is a build/test-time dependency: it is imported inside the functions here, and nothing
at run time imports this module (the runtime loads ``models/prototype.onnx``).

Usage: ``python -m tools.segmentation.prototype models/prototype.onnx``
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Final

import numpy as np
from numpy.typing import NDArray

from common.classes import COLORS_RGB, N_CLASSES, NAMES
from services.runtime import setup_logging

if TYPE_CHECKING:
    import onnx

log = logging.getLogger(__name__)

OPSET: Final = 17
#: IR version that goes with opset 17; pinned so the file does not depend on the installed onnx.
IR_VERSION: Final = 8
#: Softmax temperature in squared unit-colour distance [1].
TEMPERATURE: Final = 0.01
INPUT: Final = "rgb"
OUTPUT: Final = "probs"
INPUT_LAYOUT: Final = "rgb01_nchw"
DEFAULT_PATH: Final = Path(__file__).resolve().parents[2] / "models" / "prototype.onnx"


def linear_classifier(temperature: float = TEMPERATURE) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Weights (13, 3) and bias (13,) of ``logits = W x + b`` for RGB ``x`` in [0, 1]."""
    colors = np.asarray(COLORS_RGB, np.float64) / 255.0
    weights = 2.0 * colors / temperature
    bias = -np.sum(colors**2, axis=1) / temperature
    return weights.astype(np.float32), bias.astype(np.float32)


def build_model(temperature: float = TEMPERATURE) -> onnx.ModelProto:
    """The prototype classifier: ``rgb`` float32 (1, 3, H, W) in [0, 1] -> ``probs`` (1, 13, H, W).

    Deterministic: the same inputs give an identical ModelProto (and identical bytes).
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    weights, bias = linear_classifier(temperature)
    inits = [
        numpy_helper.from_array(weights.reshape(N_CLASSES, 3, 1, 1), "prototype_weights"),
        numpy_helper.from_array(bias, "prototype_bias"),
        numpy_helper.from_array(np.array([1], np.int64), "channel_axis"),
    ]
    # Softmax over channels written out as exp(l - max) / sum: onnxruntime's Softmax op over a
    # 13-wide axis of an NCHW tensor is ~3x slower at 240x320 than these five element-wise ops.
    nodes = [
        helper.make_node("Conv", [INPUT, "prototype_weights", "prototype_bias"], ["logits"],
                         name="nearest_colour", kernel_shape=[1, 1]),
        helper.make_node("ReduceMax", ["logits"], ["logits_max"], name="softmax_max", axes=[1], keepdims=1),
        helper.make_node("Sub", ["logits", "logits_max"], ["shifted"], name="softmax_shift"),
        helper.make_node("Exp", ["shifted"], ["expd"], name="softmax_exp"),
        helper.make_node("ReduceSum", ["expd", "channel_axis"], ["expd_sum"], name="softmax_sum", keepdims=1),
        helper.make_node("Div", ["expd", "expd_sum"], [OUTPUT], name="softmax_normalise"),
    ]
    graph = helper.make_graph(
        nodes, "tta_prototype",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, [1, 3, "H", "W"])],
        [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, [1, N_CLASSES, "H", "W"])],
        initializer=inits,
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION,
        producer_name="tta.segmenter.prototype", model_version=1,
        doc_string="Nearest-colour classifier over the 13 terrain class colours (see prototype.py).",
    )
    helper.set_model_props(model, {
        "tta.classes": ",".join(NAMES),
        "tta.input": INPUT_LAYOUT,
        "tta.temperature": repr(float(temperature)),
    })
    onnx.checker.check_model(model, full_check=True)
    return model


def write(path: Path | str, temperature: float = TEMPERATURE) -> Path:
    """Build the model and write it to ``path`` (parent folders are created); returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(build_model(temperature).SerializeToString())
    log.info("wrote prototype model to %s (%d bytes)", out, out.stat().st_size)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Write the nearest-colour prototype ONNX model.")
    parser.add_argument("out", type=Path, nargs="?", default=DEFAULT_PATH, help="output .onnx path")
    parser.add_argument("--temperature", type=float, default=TEMPERATURE,
                        help="softmax temperature in squared unit-colour distance")
    args = parser.parse_args(argv)
    if args.temperature <= 0:
        parser.error("--temperature must be > 0")
    write(args.out, args.temperature)
    return 0


if __name__ == "__main__":
    setup_logging()
    raise SystemExit(main())
