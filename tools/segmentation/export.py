"""ONNX export of a trained network and static int8 (QDQ) quantization; training-time only (torch, onnx)."""

from __future__ import annotations

import contextlib
import logging
import tempfile
import warnings
from pathlib import Path
from typing import Final

import cv2
import numpy as np
import onnx
import torch
from numpy.typing import NDArray
from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process
from torch import nn

from tools.segmentation import data

log = logging.getLogger(__name__)

OPSET: Final = 17
INPUT: Final = "image"
OUTPUT: Final = "logits"


def _set_meta(path: Path, meta: dict[str, str]) -> None:
    model = onnx.load(str(path))
    onnx.helper.set_model_props(model, meta)
    onnx.save(model, str(path))


def export_onnx(model: nn.Module, out: Path, size: tuple[int, int], meta: dict[str, str]) -> Path:
    """Export ``model`` (eval mode) to ``out``: opset 17, one file, dynamic H and W, traced at ``size``."""
    dummy = torch.zeros(1, 3, *size)
    axes = {INPUT: {2: "H", 3: "W"}, OUTPUT: {2: "H", 3: "W"}}
    with warnings.catch_warnings():  # the TorchScript exporter is chosen on purpose (docs/segmentation.md)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(model, (dummy,), str(out), opset_version=OPSET, input_names=[INPUT],
                          output_names=[OUTPUT], dynamic_axes=axes, dynamo=False, do_constant_folding=True)
    _set_meta(out, meta)
    onnx.checker.check_model(str(out))
    log.info("exported %s (%.2f MB)", out, out.stat().st_size / 1e6)
    return out


def calibration_blobs(images: list[NDArray[np.uint8]], size: tuple[int, int]) -> list[NDArray[np.float32]]:
    """Each image resized (area) to ``size`` (H, W) and normalised: (3, H, W) float32, as the network takes it."""
    h, w = size
    return [data.normalise(np.asarray(cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA), np.uint8))
            for im in images]


class _Calibration(CalibrationDataReader):
    def __init__(self, images: list[NDArray[np.uint8]], size: tuple[int, int]) -> None:
        self._blobs = iter([b[None] for b in calibration_blobs(images, size)])

    def get_next(self) -> dict[str, NDArray[np.float32]] | None:
        blob = next(self._blobs, None)
        return None if blob is None else {INPUT: blob}


def quantize_int8(fp32: Path, out: Path, images: list[NDArray[np.uint8]], size: tuple[int, int],
                  meta: dict[str, str]) -> Path:
    """Static QDQ int8 (per-channel int8 weights, uint8 activations, MinMax over ``images`` at ``size``)."""
    fp32, out = fp32.resolve(), out.resolve()
    # chdir: a failed symbolic shape inference leaves scratch files (weights, a temp model) in the cwd.
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        pre = Path(tmp) / "pre.onnx"
        try:
            quant_pre_process(str(fp32), str(pre))
        except Exception as exc:  # symbolic shape inference gives up on some dynamic graphs (ERFNet's)
            log.info("symbolic shape inference failed (%s); pre-processing without it", exc)
            quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=True)
        quantize_static(str(pre), str(out), _Calibration(images, size), quant_format=QuantFormat.QDQ,
                        per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        calibrate_method=CalibrationMethod.MinMax)
    _set_meta(out, {**meta, "tta.quantization": "int8 static QDQ, per-channel, MinMax"})
    log.info("quantized %s -> %s (%.2f MB)", fp32, out, out.stat().st_size / 1e6)
    return out
