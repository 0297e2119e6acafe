"""Torch weights back from an exported ONNX file (fp32 or static int8 QDQ); training-time only.

``tta train-segmenter --init MODEL.onnx`` fine-tunes a shipped network when its torch checkpoint is gone.
The export folds every batch norm that follows a convolution into the convolution's weight and bias
(``W' = W g / sqrt(v + eps)``, ``b' = beta + (b - m) g / sqrt(v + eps)``), names the folded tensors
``onnx::Conv_N``, keeps the other tensors under their module names, and the int8 file stores weights as
int8 with per-channel scales. To map the file back:

1. A probe copy of the network gets distinct random weights and batch-norm statistics and is exported the
   same way. Every folded weight in the probe's graph is identified by its ratio to one convolution's
   weight (a constant per output channel, equal to one batch norm's ``g / sqrt(v + eps)``): that names the
   convolution and the batch norm behind each ``onnx::Conv_N``.
2. The file's tensors are read, the int8 ones dequantized (``(q - zero_point) * scale``, per channel).
3. A folded pair is loaded as ``W = W'`` with the batch norm an identity plus ``b'``; the batch norm is
   then given statistics of its input measured on ``calibration`` images, with ``g`` and ``beta`` chosen
   so that its output is unchanged (``g = sqrt(v + eps)``, ``beta = b' + m``). In eval mode the network is
   the file's function (up to the int8 rounding); in train mode its batch statistics start where the
   data puts them, so fine-tuning starts from the file's function rather than from a re-normalised one.
"""

from __future__ import annotations

import copy
import json
import tempfile
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import onnx
import torch
from numpy.typing import NDArray
from onnx import numpy_helper
from torch import nn

from common.classes import NAMES
from common.errors import ConfigError
from tools.segmentation.export import export_onnx

F32 = NDArray[np.float32]
_DQ_SUFFIX = "_DequantizeLinear_Output"


def float_tensors(model: onnx.ModelProto) -> dict[str, F32]:
    """Every float weight of ``model`` by its exported name; int8 QDQ weights dequantized under the name
    they had before quantization, and the copies of a merged tensor under each name."""
    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    out = {k: v.astype(np.float32) for k, v in inits.items() if v.dtype == np.float32}
    for node in model.graph.node:
        if node.op_type != "DequantizeLinear" or node.input[0] not in inits:
            continue
        q = inits[node.input[0]].astype(np.float32)
        scale = inits[node.input[1]].astype(np.float32)
        zero = inits[node.input[2]].astype(np.float32) if len(node.input) > 2 else np.zeros_like(scale)
        if scale.ndim == 1 and scale.size > 1:
            axis = next((a.i for a in node.attribute if a.name == "axis"), 1)
            shape = [1] * q.ndim
            shape[axis] = -1
            scale, zero = scale.reshape(shape), zero.reshape(shape)
        out[node.output[0].removesuffix(_DQ_SUFFIX)] = (q - zero) * scale
    for node in model.graph.node:  # the export's merged tensors: Identity nodes name the copies
        if node.op_type == "Identity" and node.input[0] in out:
            out[node.output[0]] = out[node.input[0]]
    return out


def _export(model: nn.Module) -> onnx.ModelProto:
    """``model`` exported as ``tta train-segmenter`` exports (:func:`export_onnx`), read back."""
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's warnings about the probe's shapes
        return onnx.load(str(export_onnx(model, Path(tmp) / "probe.onnx", (64, 96), {})))


def _stats(bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """A batch norm's running mean and variance (it tracks them: the networks here all do)."""
    if bn.running_mean is None or bn.running_var is None:
        raise ConfigError("a batch norm without running statistics")
    return bn.running_mean, bn.running_var


def _node_inputs(model: onnx.ModelProto) -> dict[tuple[str, str], list[str]]:
    """(op type, name of its second input, i.e. the weight) -> the node's inputs, weights by their own name."""
    return {(n.op_type, n.input[1].removesuffix(_DQ_SUFFIX)): [i.removesuffix(_DQ_SUFFIX) for i in n.input]
            for n in model.graph.node if n.op_type in ("Conv", "BatchNormalization") and len(n.input) > 1}


def folded_pairs(model: nn.Module) -> tuple[onnx.ModelProto, dict[str, tuple[str, str, str | None]]]:
    """The probe export of ``model``'s architecture and, per folded weight name, (conv, batch norm, folded
    bias name). ``model`` is not changed."""
    probe = copy.deepcopy(model).eval()
    g = torch.Generator().manual_seed(12345)
    convs: dict[str, nn.Conv2d] = {}
    bns: dict[str, nn.BatchNorm2d] = {}
    with torch.no_grad():
        for name, mod in probe.named_modules():
            if isinstance(mod, nn.Conv2d):
                mod.weight.copy_(torch.rand(mod.weight.shape, generator=g) + 0.5)
                if mod.bias is not None:
                    mod.bias.copy_(torch.randn(mod.bias.shape, generator=g))
                convs[name] = mod
            elif isinstance(mod, nn.BatchNorm2d):
                n = mod.num_features
                mod.weight.copy_(torch.rand(n, generator=g) + 0.5)
                mod.bias.copy_(torch.randn(n, generator=g))
                mean, var = _stats(mod)
                mean.copy_(torch.randn(n, generator=g))
                var.copy_(torch.rand(n, generator=g) + 0.5)
                bns[name] = mod
    exported = _export(probe)
    tensors = {i.name: numpy_helper.to_array(i) for i in exported.graph.initializer}
    own = set(probe.state_dict())
    pairs: dict[str, tuple[str, str, str | None]] = {}
    for node in exported.graph.node:
        if node.op_type != "Conv" or node.input[1] in own or node.input[1] not in tensors:
            continue
        folded = tensors[node.input[1]]
        conv = [(name, ratio) for name, c in convs.items()
                if tuple(c.weight.shape) == folded.shape
                and np.allclose(ratio := (folded / c.weight.detach().numpy()).reshape(folded.shape[0], -1),
                                ratio[:, :1], rtol=1e-4)]
        if len(conv) != 1:
            raise ConfigError(f"{node.input[1]}: {len(conv)} convolutions match the folded weight")
        conv_name, ratio = conv[0]
        bn = [name for name, b in bns.items() if b.num_features == folded.shape[0] and np.allclose(
            (b.weight / torch.sqrt(_stats(b)[1] + b.eps)).detach().numpy(), ratio[:, 0], rtol=1e-4)]
        if len(bn) != 1:
            raise ConfigError(f"{node.input[1]}: {len(bn)} batch norms match the folded weight")
        pairs[node.input[1]] = (conv_name, bn[0], node.input[2] if len(node.input) > 2 else None)
    return exported, pairs


_ORT_W, _ORT_B = "ConvBnFusion_W_", "ConvBnFusion_BN_B_"


def _runtime_folds(model: onnx.ModelProto) -> list[tuple[str, str, str, str]]:
    """(conv, batch norm, weight name, bias name) of the convolutions that onnxruntime's graph optimizer
    (the int8 pre-processing) folded with their batch norm: named ``ConvBnFusion_W_<conv>.weight`` and
    ``ConvBnFusion_BN_B_<batch norm>.bias`` (transposed convolutions, which the export does not fold)."""
    out = []
    for node in model.graph.node:
        if len(node.input) < 3:
            continue
        w, b = (node.input[i].removesuffix(_DQ_SUFFIX) for i in (1, 2))
        if w.startswith(_ORT_W) and b.startswith(_ORT_B):
            out.append((w[len(_ORT_W):].removesuffix(".weight"), b[len(_ORT_B):].removesuffix(".bias"), w, b))
    return out


def check_meta(model: onnx.ModelProto, path: Path, arch: str) -> None:
    """:raises ConfigError: the file says it holds another architecture or another class list."""
    meta = {p.key: p.value for p in model.metadata_props}
    if meta.get("tta.arch", arch) != arch:
        raise ConfigError(f"{path}: an ONNX export of {meta['tta.arch']!r}, not {arch!r}")
    if "tta.classes" in meta and meta["tta.classes"].split(",") != list(NAMES):
        raise ConfigError(f"{path}: classes {meta['tta.classes']}, not the 13 classes")


def load_onnx_weights(model: nn.Module, path: Path, arch: str, calibration: Iterable[torch.Tensor]) -> None:
    """Load the weights of ``path`` (this project's export of ``arch``, fp32 or int8 QDQ) into ``model``.

    ``calibration``: normalised image batches (N, 3, H, W) for the batch norms' statistics (module doc).

    :raises ConfigError: unreadable file, another architecture, or tensors that do not fit.
    """
    try:
        source = onnx.load(str(path))
    except Exception as e:  # onnx raises DecodeError, OSError, google.protobuf errors
        raise ConfigError(f"{path}: not a readable ONNX file ({e})") from e
    check_meta(source, path, arch)
    probe, pairs = folded_pairs(model)
    tensors = float_tensors(source)
    # The export merges equal tensors (two batch norms of one input share their statistics): a name the
    # probe has and the file lacks is found at the same input of the file's node with the same weight.
    src_nodes, probe_nodes = _node_inputs(source), _node_inputs(probe)

    def get(name: str) -> F32:
        if name in tensors:
            return tensors[name]
        for key, inputs in probe_nodes.items():
            if name in inputs and key in src_nodes:
                alias = src_nodes[key][inputs.index(name)]
                if alias in tensors:
                    return tensors[alias]
        raise ConfigError(f"{path}: no tensor {name!r}; not an export of {arch}?")

    state = model.state_dict()
    new: dict[str, torch.Tensor] = {}
    folded_bns: dict[str, NDArray[np.float32]] = {}
    for wname, (conv, bn, bname) in pairs.items():
        new[conv + ".weight"] = torch.from_numpy(get(wname).copy())
        if conv + ".bias" in state:
            new[conv + ".bias"] = torch.zeros_like(state[conv + ".bias"])
        bias = get(bname) if bname is not None else np.zeros(state[bn + ".bias"].shape, np.float32)
        folded_bns[bn] = bias
    for conv, bn, wname, bname in _runtime_folds(source):  # folded by onnxruntime's pre-processing
        new[conv + ".weight"] = torch.from_numpy(get(wname).copy())
        if conv + ".bias" in state:
            new[conv + ".bias"] = torch.zeros_like(state[conv + ".bias"])
        folded_bns[bn] = get(bname)
    for key in state:
        if key in new or key.endswith("num_batches_tracked") or key.rsplit(".", 1)[0] in folded_bns:
            continue
        new[key] = torch.from_numpy(get(key).copy())
    for key, value in new.items():
        if tuple(value.shape) != tuple(state[key].shape):
            raise ConfigError(f"{path}: {key} is {tuple(value.shape)}, {arch} needs {tuple(state[key].shape)}")
    modules = dict(model.named_modules())
    with torch.no_grad():
        model.load_state_dict({**state, **new})
        for bn_name, bias in folded_bns.items():
            bn = modules[bn_name]
            assert isinstance(bn, nn.BatchNorm2d)
            bn.weight.fill_(1.0)
            bn.bias.copy_(torch.from_numpy(bias))
            mean, var = _stats(bn)
            mean.zero_()
            var.fill_(1.0 - bn.eps)
    _calibrate(model, {n: modules[n] for n in folded_bns}, calibration)


def _calibrate(model: nn.Module, bns: dict[str, nn.Module], calibration: Iterable[torch.Tensor]) -> None:
    """Give each identity-plus-bias batch norm its input's statistics without changing its output."""
    sums: dict[str, list[torch.Tensor]] = {n: [] for n in bns}

    def hook(name: str) -> Callable[[nn.Module, tuple[torch.Tensor, ...]], None]:
        def record(_m: nn.Module, args: tuple[torch.Tensor, ...]) -> None:
            x = args[0].detach().double()
            sums[name].append(torch.stack([x.mean((0, 2, 3)), (x * x).mean((0, 2, 3))]))
        return record

    handles = [m.register_forward_pre_hook(hook(n)) for n, m in bns.items()]
    model.eval()
    try:
        with torch.no_grad():
            for batch in calibration:
                model(batch)
    finally:
        for h in handles:
            h.remove()
    with torch.no_grad():
        for name, bn in bns.items():
            if not sums[name]:
                raise ConfigError("no calibration images for the batch norms")
            first, second = torch.stack(sums[name]).mean(0)
            mean, var = first, (second - first * first).clamp_min(0.0)
            assert isinstance(bn, nn.BatchNorm2d)
            running_mean, running_var = _stats(bn)
            running_mean.copy_(mean.float())
            running_var.copy_(var.float())
            bn.weight.copy_(torch.sqrt(var + bn.eps).float())
            bn.bias.add_(mean.float())


def describe(path: Path) -> str:
    """The training record stored in an ONNX file's metadata, for a log line."""
    meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    try:
        rec = json.loads(meta.get("tta.train", "{}"))
    except json.JSONDecodeError:
        rec = {}
    return f"{meta.get('tta.arch', '?')} trained {rec.get('epochs', '?')} epochs on {rec.get('data', '?')}"
