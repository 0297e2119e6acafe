"""One ONNX segmentation model behind a small, checked interface (onnxruntime, CPU).

The contract a model file must meet, checked when it is loaded:

- exactly one input, float32, 4-D ``(1, 3, H, W)``: RGB, channels first; ``H``/``W`` fixed or dynamic;
- exactly one output, float32, 4-D ``(1, 13, h, w)``: per-class probabilities or logits in class-id
  order (:data:`common.classes.NAMES`); if the model's metadata has ``tta.classes`` it must match.

The wrapper turns a uint8 RGB image into that input (resize to the configured input size, else to
the model's fixed size if it has one, ``/255``, optional per-channel mean/std) and the output into
class ids and a confidence in (0, 1]. A model whose channels are in another class order declares it
(``classes``, names of :data:`common.classes.NAMES`); its output is re-ordered to class-id order.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import cv2
import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray

from common.classes import N_CLASSES, NAMES
from common.errors import ConfigError, InvalidInput, ModelError
from common.kernels.planes import argmax_planes

log = logging.getLogger(__name__)

MIN_SIDE_PX: Final = 8
#: Channel sums within this of 1 (and values in [0, 1]) mean the output is already probabilities.
PROB_SUM_TOL: Final = 1e-3
WARMUP_SIDE_PX: Final = 64


@dataclass(frozen=True, slots=True)
class Prediction:
    """One segmented image: ``classes`` (H, W) uint8 ids 0-12, ``confidence`` (H, W) float32 in (0, 1]
    (the winning class's probability), ``latency_ms`` the wall time of the whole predict call [ms]."""

    classes: NDArray[np.uint8]
    confidence: NDArray[np.float32]
    latency_ms: float


def _dims(shape: object) -> list[int | str | None]:
    return list(shape) if isinstance(shape, list | tuple) else []


class SegmentationModel:
    """An ONNX model file loaded into an onnxruntime CPU session; see the module docstring.

    :param path: the ``.onnx`` file.
    :param intra_op_num_threads: onnxruntime threads for one inference (>= 1).
    :param mean, std: per-channel RGB normalisation applied after ``/255`` (``(x/255 - mean) / std``);
        ``None`` means none.
    :param input_size: (H, W) frames are resized to before inference [px]; ``None``: the model's fixed
        size, or the frame's own size for a dynamic model. Must equal a fixed model size.
    :param classes: the class name of each output channel, a permutation of ``NAMES`` (default ``NAMES``).
    :param spinning: let onnxruntime's threads busy-wait between ops; turn off when several sessions
        share the cores (an ensemble), where spinning makes them slow each other down.
    :raises ModelError: missing or unloadable file, or an interface other than the contract above.
    :raises ConfigError: bad thread count, mean/std, input size or class order.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        intra_op_num_threads: int = 2,
        mean: Sequence[float] | None = None,
        std: Sequence[float] | None = None,
        input_size: tuple[int, int] | None = None,
        classes: Sequence[str] | None = None,
        spinning: bool = True,
    ) -> None:
        self.path = Path(path)
        if intra_op_num_threads < 1:
            raise ConfigError(f"intra_op_num_threads must be >= 1 (got {intra_op_num_threads})")
        if input_size is not None and min(input_size) < MIN_SIDE_PX:
            raise ConfigError(f"input_size must be at least {MIN_SIDE_PX} px a side (got {input_size})")
        self.intra_op_num_threads = intra_op_num_threads
        self.spinning = spinning
        self.classes = tuple(NAMES if classes is None else classes)
        if sorted(self.classes) != sorted(NAMES):
            raise ConfigError(f"classes must name each of the {N_CLASSES} classes once ({', '.join(NAMES)}); "
                              f"got {list(self.classes)}")
        self._order = None if self.classes == NAMES else np.array([self.classes.index(n) for n in NAMES])
        self._mean = _channel_vector("mean", mean, 0.0)
        self._std = _channel_vector("std", std, 1.0)
        if np.any(self._std <= 0):
            raise ConfigError(f"std must be > 0 per channel (got {std})")
        self._scale = (1.0 / (255.0 * self._std)).reshape(1, 3, 1, 1)
        self._offset = None if mean is None else (-self._mean / self._std).reshape(1, 3, 1, 1)
        self._session = self._open()
        self._input, self._output = self._check_interface()
        fixed = self._fixed_size()
        if input_size is not None and fixed is not None and tuple(input_size) != fixed:
            raise self._error(f"input size {tuple(input_size)} (configured)", f"a fixed input of {fixed}")
        self.input_size = tuple(input_size) if input_size is not None else fixed
        self.metadata: dict[str, str] = dict(self._session.get_modelmeta().custom_metadata_map)
        self._check_metadata()
        #: Whether the outputs are probabilities (checked once at load) rather than logits.
        self.gives_probabilities = self._warm_up()
        log.info("loaded model %s: input %s, output %s, %d threads", self.path, self._input.shape,
                 self._output.shape, intra_op_num_threads)

    @property
    def name(self) -> str:
        """The file's stem, as reported in ``SemanticImage.model``."""
        return self.path.stem

    def predict(self, rgb: NDArray[np.uint8]) -> Prediction:
        """Segment one RGB image (H, W, 3) uint8; returns ids and confidence at (H, W).

        :raises InvalidInput: not an (H, W, 3) uint8 array, empty, or a side under 8 px.
        :raises ModelError: the model produced an output of the wrong shape.
        """
        t0 = time.perf_counter()
        classes, confidence = decide(self.scores(rgb), self.gives_probabilities)
        return Prediction(*fit(classes, confidence, rgb.shape[:2]), (time.perf_counter() - t0) * 1e3)

    def scores(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """The model's raw output (13, h, w) in class-id order, at the model's output size.

        :raises InvalidInput: as :meth:`predict`.
        """
        _check_image(rgb)
        out = self._run(self._prepare(rgb))
        return out if self._order is None else out[self._order]

    def probabilities(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Class probabilities (13, h, w) in class-id order (softmax applied when the model gives logits)."""
        return to_probabilities(self.scores(rgb), self.gives_probabilities)

    def _open(self) -> ort.InferenceSession:
        if not self.path.is_file():
            raise ModelError(str(self.path), "no such file")
        opts = ort.SessionOptions()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.intra_op_num_threads = self.intra_op_num_threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        if not self.spinning:
            opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            return ort.InferenceSession(str(self.path), sess_options=opts, providers=["CPUExecutionProvider"])
        # onnxruntime raises several unrelated pybind exception types for unreadable models.
        except Exception as exc:
            raise ModelError(str(self.path), f"cannot be loaded by onnxruntime: {exc}") from exc

    def _check_interface(self) -> tuple[ort.NodeArg, ort.NodeArg]:
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        if len(inputs) != 1 or len(outputs) != 1:
            raise self._error("one input and one output", f"{len(inputs)} inputs, {len(outputs)} outputs")
        inp, out = inputs[0], outputs[0]
        ishape, oshape = _dims(inp.shape), _dims(out.shape)
        if inp.type != "tensor(float)" or len(ishape) != 4 or ishape[1] != 3:
            raise self._error("input float32 (1, 3, H, W)", f"input {inp.name!r} {inp.type} {ishape}")
        if isinstance(ishape[0], int) and ishape[0] != 1:
            raise self._error("input batch size 1", f"input {inp.name!r} {ishape}")
        if out.type != "tensor(float)" or len(oshape) not in (0, 4):
            raise self._error(f"output float32 (1, {N_CLASSES}, h, w)",
                              f"output {out.name!r} {out.type} {oshape}")
        if oshape and isinstance(oshape[1], int) and oshape[1] != N_CLASSES:
            raise self._error(f"output with {N_CLASSES} channels", f"output {out.name!r} {oshape}")
        return inp, out

    def _fixed_size(self) -> tuple[int, int] | None:
        h, w = _dims(self._input.shape)[2:]
        return (h, w) if isinstance(h, int) and isinstance(w, int) and h > 0 and w > 0 else None

    def _check_metadata(self) -> None:
        declared = self.metadata.get("tta.classes")
        if declared is not None and declared.split(",") != list(self.classes):
            raise self._error(f"tta.classes {','.join(self.classes)}", f"tta.classes {declared}")

    def _warm_up(self) -> bool:
        # One run at load: the first inference allocates, and a symbolic channel count is checked here.
        # Returns whether the model ends in a softmax (its output sums to 1 for any input).
        h, w = self.input_size or (WARMUP_SIDE_PX, WARMUP_SIDE_PX)
        try:
            out = self._run(np.zeros((1, 3, h, w), np.float32))
        except ModelError:
            raise
        except Exception as exc:  # onnxruntime's runtime failures have no common base class
            raise ModelError(str(self.path), f"fails on a {h}x{w} input: {exc}") from exc
        return is_probabilities(out)

    def _prepare(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        if self.input_size is not None and rgb.shape[:2] != self.input_size:
            h, w = self.input_size
            shrink = h * w < rgb.shape[0] * rgb.shape[1]
            rgb = np.asarray(cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR),
                             np.uint8)
        # (x/255 - mean) / std as one multiply-add, on the channels-first copy.
        x = np.ascontiguousarray(rgb.transpose(2, 0, 1)[None], dtype=np.float32)
        x *= self._scale
        if self._offset is not None:
            x += self._offset
        return x

    def _run(self, blob: NDArray[np.float32]) -> NDArray[np.float32]:
        out = np.asarray(self._session.run([self._output.name], {self._input.name: blob})[0])
        if out.ndim != 4 or out.shape[:2] != (1, N_CLASSES):
            raise self._error(f"output (1, {N_CLASSES}, h, w)", f"output of shape {out.shape}")
        return np.asarray(out[0], np.float32)

    def _error(self, expected: str, found: str) -> ModelError:
        return ModelError(str(self.path), f"expected {expected}, found {found}")


def _channel_vector(name: str, values: Sequence[float] | None, default: float) -> NDArray[np.float32]:
    if values is None:
        return np.full(3, default, np.float32)
    vec = np.asarray(values, np.float32)
    if vec.shape != (3,) or not np.all(np.isfinite(vec)):
        raise ConfigError(f"{name} must be 3 finite numbers (R, G, B), got {values}")
    return vec


def _check_image(rgb: object) -> None:
    if not isinstance(rgb, np.ndarray):
        raise InvalidInput("image", f"expected a numpy array, got {type(rgb).__name__}", kind="type")
    if rgb.size == 0:
        raise InvalidInput("image", f"empty array of shape {rgb.shape}", kind="empty")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InvalidInput("image", f"expected shape (H, W, 3), got {rgb.shape}", kind="shape")
    if rgb.dtype != np.uint8:
        raise InvalidInput("image", f"expected dtype uint8, got {rgb.dtype}", kind="dtype")
    if min(rgb.shape[:2]) < MIN_SIDE_PX:
        raise InvalidInput("image", f"{rgb.shape[0]}x{rgb.shape[1]} px is below {MIN_SIDE_PX} px a side",
                           kind="size")


def is_probabilities(scores: NDArray[np.float32]) -> bool:
    """Whether (13, h, w) scores are already probabilities (non-negative, summing to 1 per pixel)."""
    sums = np.sum(scores, axis=0)
    return bool(scores.min() >= -PROB_SUM_TOL and float(np.max(np.abs(sums - 1.0))) <= PROB_SUM_TOL)


def to_probabilities(scores: NDArray[np.float32], probabilities: bool | None = None) -> NDArray[np.float32]:
    """(13, h, w) probabilities or logits -> probabilities (a softmax over the channels for logits).

    ``probabilities`` says which the scores are (``None``: check them).
    """
    if is_probabilities(scores) if probabilities is None else probabilities:
        return scores
    e: NDArray[np.float32] = np.subtract(scores, np.max(scores, axis=0, keepdims=True), dtype=np.float32)
    np.exp(e, out=e)
    e /= np.sum(e, axis=0, keepdims=True)
    return e


def fit(classes: NDArray[np.uint8], confidence: NDArray[np.float32],
        size: tuple[int, ...]) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Ids and confidence resized (nearest) to ``size`` (H, W) when the model worked at another size."""
    h, w = size[:2]
    if classes.shape == (h, w):
        return classes, confidence
    return (np.asarray(cv2.resize(classes, (w, h), interpolation=cv2.INTER_NEAREST), np.uint8),
            np.asarray(cv2.resize(confidence, (w, h), interpolation=cv2.INTER_NEAREST), np.float32))


def decide(scores: NDArray[np.float32],
           probabilities: bool | None = None) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """(13, h, w) probabilities or logits -> ids (h, w) uint8 and the winner's probability (h, w).

    ``probabilities`` says which the scores are (``None``: check them). Ties go to the lower id.
    """
    classes, top = argmax_planes(scores)
    if is_probabilities(scores) if probabilities is None else probabilities:
        confidence = top
    else:  # logits: softmax probability of the winner, 1 / sum_k exp(l_k - l_max)
        e = np.subtract(scores, top[None], dtype=np.float32)
        np.exp(e, out=e)
        confidence = np.float32(1.0) / np.sum(e, axis=0)
    # Rounding can put a probability a hair outside (0, 1]; the contract is the open-closed interval.
    np.clip(confidence, np.finfo(np.float32).tiny, np.float32(1.0), out=confidence)
    return classes, confidence.astype(np.float32, copy=False)
