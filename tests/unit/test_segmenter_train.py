"""Training side (torch, the `train` extra; skipped without torch): torch -> ONNX -> onnxruntime gives the
same classes, int8 QDQ stays close, and `tta train-segmenter` runs end to end on a tiny data set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.classes import N_CLASSES, NAMES
from services.segmenter.model import SegmentationModel
from tools.segmentation.data import MEAN, STD, normalise

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from tools.segmentation.export import export_onnx, quantize_int8  # noqa: E402
from tools.segmentation.nets import ARCHS, build  # noqa: E402


def image(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (h // 8 + 1, w // 8 + 1, 3), dtype=np.uint8)
    return np.ascontiguousarray(base.repeat(8, 0).repeat(8, 1)[:h, :w])  # blocky, so classes are not all ties


def torch_classes(net: torch.nn.Module, rgb: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        out = net(torch.from_numpy(normalise(rgb))[None])
    return out.argmax(1)[0].numpy().astype(np.uint8)


@pytest.mark.parametrize("arch", sorted(ARCHS))
def test_torch_onnx_onnxruntime_round_trip_gives_the_same_classes(arch: str, tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = build(arch, N_CLASSES).eval()
    f = export_onnx(net, tmp_path / f"{arch}.onnx", (64, 96), {"tta.classes": ",".join(NAMES)})
    rgb = image(64, 96)
    m = SegmentationModel(f, mean=MEAN, std=STD)
    pred = m.predict(rgb)
    agree = float(np.mean(pred.classes == torch_classes(net, rgb)))
    assert agree > 0.999, agree
    # Dynamic H and W: another size runs without re-export (multiples of 8).
    other = image(48, 80, seed=1)
    assert float(np.mean(m.predict(other).classes == torch_classes(net, other))) > 0.999


@pytest.mark.parametrize(("stride", "dil"), [(16, (2, 3, 6, 9, 12)), (8, (3, 6, 12, 18, 24))])
def test_denseaspp_runs_at_its_output_stride(stride: int, dil: tuple[int, ...]) -> None:
    from tools.segmentation.nets.denseaspp import DenseASPPMobileNetV2

    net = DenseASPPMobileNetV2(N_CLASSES, output_stride=stride).eval()
    with torch.no_grad():
        x = torch.zeros(1, 3, 64, 96)
        assert tuple(net.backbone(x).shape[-2:]) == (64 // stride, 96 // stride)
        assert tuple(net(x).shape) == (1, N_CLASSES, 64, 96)  # logits at the input size
    assert tuple(layer[5].dilation[0] for layer in net.aspp) == dil


def test_int8_qdq_model_loads_and_mostly_agrees(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = build("denseaspp_mbv2", N_CLASSES).eval()
    f = export_onnx(net, tmp_path / "fp32.onnx", (64, 96), {})
    q = quantize_int8(f, tmp_path / "int8.onnx", [image(64, 96, s) for s in range(4)], (64, 96), {"tta.arch": "x"})
    m = SegmentationModel(q, mean=MEAN, std=STD)
    assert m.metadata["tta.quantization"].startswith("int8")
    # Random weights give near-ties between classes (argmax margins ~1e-3), so compare the scores, not the
    # argmax: int8 must follow the fp32 network's output closely.
    rgb = image(64, 96, 9)
    fp32, int8 = SegmentationModel(f, mean=MEAN, std=STD).scores(rgb), m.scores(rgb)
    assert fp32.shape == int8.shape == (N_CLASSES, 64, 96)
    assert float(np.corrcoef(fp32.ravel(), int8.ravel())[0, 1]) > 0.98
    assert float(np.mean(np.abs(fp32 - int8))) < 0.1 * float(np.std(fp32))


def test_train_segmenter_command_end_to_end(tmp_path: Path) -> None:
    from tools.datasets.sim import write_dataset
    from tta import cli as offline

    write_dataset(tmp_path / "ds", 10, seed=3)
    out = tmp_path / "m.onnx"
    rc = offline.main(["train-segmenter", "--data", str(tmp_path / "ds"), "--arch", "erfnet", "-o", str(out),
                       "--epochs", "1", "--size", "64x80", "--batch", "2", "--val-limit", "1",
                       "--export-size", "64x96"])
    assert rc == 0 and out.is_file()
    m = SegmentationModel(out, mean=MEAN, std=STD, input_size=(64, 96))
    assert m.metadata["tta.arch"] == "erfnet" and m.metadata["tta.classes"] == ",".join(NAMES)
    assert m.predict(image(120, 160)).classes.shape == (120, 160)


def test_a_checkpoint_restores_the_trained_weights_and_refuses_another_arch(tmp_path: Path) -> None:
    from tools.datasets.sim import write_dataset
    from tta import cli as offline

    write_dataset(tmp_path / "ds", 6, seed=4)
    common = ["train-segmenter", "--data", str(tmp_path / "ds"), "--size", "64x80", "--batch", "2",
              "--val-limit", "1", "--export-size", "64x96"]
    ckpt = tmp_path / "w.pt"
    assert offline.main([*common, "--arch", "denseaspp_mbv2", "-o", str(tmp_path / "a.onnx"), "--epochs", "1",
                         "--checkpoint", str(ckpt)]) == 0
    # no further training: the export from the checkpoint is the trained network, not a fresh one
    assert offline.main([*common, "--arch", "denseaspp_mbv2", "-o", str(tmp_path / "b.onnx"), "--epochs", "0",
                         "--init", str(ckpt)]) == 0
    assert offline.main([*common, "--arch", "denseaspp_mbv2", "-o", str(tmp_path / "c.onnx"), "--epochs", "0",
                         "--seed", "5"]) == 0
    rgb = image(64, 96, 3)
    a, b, c = (SegmentationModel(tmp_path / f"{n}.onnx", mean=MEAN, std=STD).scores(rgb) for n in "abc")
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    assert float(np.max(np.abs(a - c))) > 1e-3
    assert offline.main([*common, "--arch", "erfnet", "-o", str(tmp_path / "d.onnx"), "--epochs", "0",
                         "--init", str(ckpt)]) == 2


def test_class_weights_are_inverse_sqrt_frequency_mean_one_capped_and_ignore_unknown() -> None:
    from common.classes import UNKNOWN
    from tools.segmentation.train import class_weights

    a = np.zeros((10, 100), np.uint8)  # 900 px class 0, 100 px class 1
    a[9] = 1
    b = np.full((5, 5), UNKNOWN, np.uint8)  # unknown pixels do not count
    w = class_weights([a, b])
    assert w.dtype == np.float32 and w.shape == (N_CLASSES,)
    raw = np.array([1 / np.sqrt(0.9), 1 / np.sqrt(0.1)])
    np.testing.assert_allclose(w[:2], raw / raw.mean(), rtol=1e-6)  # mean 1 over the classes present
    assert np.all(w[2:] == 0)  # absent classes get no weight
    c = np.append(np.repeat(np.arange(12, dtype=np.uint8), 100_000), np.uint8(12))  # class 12: one pixel
    wc = class_weights([c])
    assert wc[12] == pytest.approx(10.0) and np.all(wc[:12] < 1)  # ~12.5 before the cap of 10


def _no_dropout(net: torch.nn.Module) -> torch.nn.Module:
    for m in net.modules():
        if isinstance(m, torch.nn.Dropout | torch.nn.Dropout2d):
            m.eval()
    return net


def _trained_like(arch: str, seed: int, images: torch.Tensor) -> torch.nn.Module:
    """A network whose batch norms hold distinct affine terms and the statistics of ``images``, as a trained
    one's hold its data's (a fresh network's are all equal, and the export merges equal tensors)."""
    torch.manual_seed(seed)
    net = build(arch, N_CLASSES)
    g = torch.Generator().manual_seed(seed)
    bns = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    with torch.no_grad():
        for m in bns:
            m.weight.copy_(0.5 + torch.rand(m.num_features, generator=g))
            m.bias.copy_(0.1 * torch.randn(m.num_features, generator=g))
            m.momentum = None  # a cumulative average: one pass sets the statistics of that pass
        _no_dropout(net.train())(images)
    for m in bns:
        m.momentum = 0.1
    return net.eval()


@pytest.mark.parametrize("arch", sorted(ARCHS))
def test_weights_come_back_from_an_exported_file_with_folded_batch_norms(arch: str, tmp_path: Path) -> None:
    from common.errors import ConfigError
    from tools.segmentation.onnx_weights import load_onnx_weights

    calib = torch.from_numpy(np.stack([normalise(image(64, 96, s)) for s in range(4)]))
    net = _trained_like(arch, 2, calib)
    meta = {"tta.arch": arch, "tta.classes": ",".join(NAMES)}
    f = export_onnx(net, tmp_path / "fp32.onnx", (64, 96), meta)
    back = build(arch, N_CLASSES)
    load_onnx_weights(back, f, arch, calib.split(2))
    x = torch.from_numpy(normalise(image(64, 96, 7)))[None]
    with torch.no_grad():
        want, got = net(x), back.eval()(x)
        assert float(torch.max(torch.abs(want - got))) < 1e-3 * float(torch.std(want))
        # the folded batch norms got the calibration images' statistics: in train mode, on those images,
        # the network computes (nearly) the function it had, where identity batch norms would not
        _no_dropout(back.train())
        drift = torch.mean(torch.abs(back(calib) - net(calib))) / torch.std(net(calib))
        assert float(drift) < 0.2, float(drift)
    # onnxruntime's pre-processing for int8 folds what the export left (ERFNet's transposed convolutions)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    quant_pre_process(str(f), str(tmp_path / "pre.onnx"), skip_symbolic_shape=True)
    pre = build(arch, N_CLASSES)
    load_onnx_weights(pre, tmp_path / "pre.onnx", arch, calib.split(2))
    with torch.no_grad():
        assert float(torch.max(torch.abs(want - pre.eval()(x)))) < 1e-3 * float(torch.std(want))
    # the int8 file: its weights dequantized, so close to the fp32 network only (measured 0.955 DenseASPP,
    # 0.997 DDRNet, 0.82 ERFNet, whose 16 factorised layers compound the rounding of these random weights)
    q = quantize_int8(f, tmp_path / "int8.onnx", [image(64, 96, s) for s in range(4)], (64, 96), meta)
    from_q = build(arch, N_CLASSES)
    load_onnx_weights(from_q, q, arch, calib.split(2))
    with torch.no_grad():
        a, b = net(x).ravel().numpy(), from_q.eval()(x).ravel().numpy()
    assert float(np.corrcoef(a, b)[0, 1]) > 0.75
    other = "erfnet" if arch != "erfnet" else "ddrnet23_slim"
    with pytest.raises(ConfigError, match="not"):
        load_onnx_weights(build(other, N_CLASSES), f, other, calib.split(2))


def test_init_from_an_exported_file_continues_from_its_function(tmp_path: Path) -> None:
    from tools.datasets.sim import write_dataset
    from tta import cli as offline

    write_dataset(tmp_path / "ds", 6, seed=4)
    common = ["train-segmenter", "--data", str(tmp_path / "ds"), "--size", "64x80", "--batch", "2",
              "--val-limit", "1", "--export-size", "64x96", "--arch", "denseaspp_mbv2"]
    assert offline.main([*common, "-o", str(tmp_path / "a.onnx"), "--epochs", "1"]) == 0
    # no further training: the re-export of the exported file computes what the file computes
    assert offline.main([*common, "-o", str(tmp_path / "b.onnx"), "--epochs", "0",
                         "--init", str(tmp_path / "a.onnx")]) == 0
    rgb = image(64, 96, 3)
    a, b = (SegmentationModel(tmp_path / f"{n}.onnx", mean=MEAN, std=STD).scores(rgb) for n in "ab")
    assert float(np.max(np.abs(a - b))) < 1e-3 * float(np.std(a))
    assert offline.main([*common[:-1], "erfnet", "-o", str(tmp_path / "c.onnx"), "--epochs", "0",
                         "--init", str(tmp_path / "a.onnx")]) == 2
