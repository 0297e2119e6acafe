"""``tta train-segmenter``: train one network on a labelled data set, export to ONNX.

The data set is ``--data DIR`` (images + Table-1 colour-coded labels, as ``tta sim dataset`` writes) or
``--dataset KIND DIR`` with KIND one of ``table1``, ``rugd``, ``rellis3d`` (the public off-road sets in
their published layouts, their classes mapped to ours: :mod:`tools.segmentation.datasets`). Validation
uses the data set's own val split. RUGD and RELLIS-3D frames are resized to ``--export-size`` at load.

Needs the ``train`` extra (torch, onnx); imported only by this command, never by the service.

The export is ONNX opset 17 with **dynamic H and W** (``image`` (1, 3, H, W) float32, ``(x/255 - mean) /
std`` with ImageNet mean/std, -> ``logits`` (1, 13, H, W)); the segmenter resizes frames to the slot's
``input_size``. With ``--int8`` the written file is a static int8 QDQ model (per-channel weights,
calibrated on training images at ``--export-size``); the fp32 file goes to ``--fp32-out`` if given.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

from common.classes import N_CLASSES, NAMES, UNKNOWN
from common.errors import ConfigError
from services.runtime import setup_logging
from tools.segmentation import data, datasets
from tools.segmentation.export import calibration_blobs, export_onnx, quantize_int8
from tools.segmentation.metrics import confusion, scores
from tools.segmentation.nets import ARCHS, build
from tools.segmentation.onnx_weights import describe, load_onnx_weights

log = logging.getLogger(__name__)

#: How ``--dataset``'s first value appears in the usage line.
DATASET_KINDS = "rugd|rellis3d|table1"


def pixel_share(labels: list[NDArray[np.uint8]]) -> NDArray[np.float64]:
    """Share of each class among the labelled pixels."""
    counts = np.zeros(N_CLASSES, np.float64)
    for lab in labels:
        counts += np.bincount(lab[lab != UNKNOWN].ravel(), minlength=N_CLASSES)[:N_CLASSES]
    share: NDArray[np.float64] = counts / max(counts.sum(), 1.0)
    return share


def class_weights(labels: list[NDArray[np.uint8]], max_weight: float = 10.0) -> NDArray[np.float32]:
    """1/sqrt(pixel share) per class, scaled to mean 1 over the classes present, capped at ``max_weight``."""
    share = pixel_share(labels)
    w = np.where(share > 0, 1.0 / np.sqrt(np.maximum(share, 1e-12)), 0.0)
    w /= w[share > 0].mean()
    return np.minimum(w, max_weight).astype(np.float32)


def rare_classes(labels: list[NDArray[np.uint8]], below: float) -> tuple[int, ...]:
    """Classes present in ``labels`` with a pixel share under ``below``."""
    share = pixel_share(labels)
    return tuple(int(c) for c in np.flatnonzero((share > 0) & (share < below)))


def batches(images: list[NDArray[np.uint8]], labels: list[NDArray[np.uint8]], aug: data.Augment, batch: int,
            rng: np.random.Generator) -> Any:
    order = rng.permutation(len(images))
    for i in range(0, len(order) - batch + 1, batch):
        xs, ys = [], []
        for j in order[i:i + batch]:
            rgb, lab = aug(images[j], labels[j], rng)
            xs.append(data.normalise(rgb))
            ys.append(lab.astype(np.int64))
        yield torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ys))


@torch.no_grad()
def evaluate(model: nn.Module, images: list[NDArray[np.uint8]], labels: list[NDArray[np.uint8]]) -> dict[str, float]:
    model.eval()
    cm = np.zeros((N_CLASSES, N_CLASSES + 1), np.int64)
    for rgb, lab in zip(images, labels, strict=True):
        pred = model(torch.from_numpy(data.normalise(rgb))[None]).argmax(1)[0].numpy().astype(np.uint8)
        cm += confusion(lab, pred)
    s = scores(cm)
    return {"pixel_accuracy": s.pixel_accuracy, "mean_iou": s.mean_iou}


def load_size(layout: datasets.Layout, a: argparse.Namespace) -> tuple[int, int] | None:
    """Camera-resolution video frames are trained at the size the network runs at; other sets as stored."""
    return a.export_size if layout.video else None


def train(model: nn.Module, a: argparse.Namespace, layout: datasets.Layout) -> dict[str, Any]:
    images, labels = datasets.load(layout, "train", a.limit, load_size(layout, a))
    val_images: list[NDArray[np.uint8]] = []
    val_labels: list[NDArray[np.uint8]] = []
    if layout.has("val"):
        val_images, val_labels = datasets.load(layout, "val", a.val_limit, load_size(layout, a))
    else:
        log.warning("%s: no val split, training without validation", layout.root)
    weights = torch.from_numpy(class_weights(labels))
    focus = rare_classes(labels, a.rare_share) if a.focus_p > 0 else ()
    log.info("crops focus on %s with p = %.2f", [NAMES[c] for c in focus], a.focus_p)
    aug = data.Augment(size=a.size, focus=focus, focus_p=a.focus_p)
    steps = a.epochs * (len(images) // a.batch)
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=max(steps, 1), pct_start=0.1)
    rng = np.random.default_rng(a.seed)
    history, t0 = [], time.perf_counter()
    for epoch in range(a.epochs):
        model.train()
        losses = []
        for x, y in batches(images, labels, aug, a.batch, rng):
            loss = F.cross_entropy(model(x), y, weight=weights, ignore_index=UNKNOWN)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
        rec: dict[str, float] = {"epoch": epoch + 1, "loss": float(np.mean(losses)),
                                 "elapsed_s": round(time.perf_counter() - t0, 1)}
        if val_images:
            rec.update(evaluate(model, val_images, val_labels))
        history.append(rec)
        log.info("epoch %s", json.dumps(rec))
    return {"train_images": len(images), "val_images": len(val_images), "train_s": time.perf_counter() - t0,
            "history": history}


def load_checkpoint(model: nn.Module, path: Path, arch: str) -> None:
    """Load a ``--checkpoint`` file's weights into ``model``.

    :raises ConfigError: unreadable file, another architecture or class list, or weights that do not fit.
    """
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError) as e:
        raise ConfigError(f"{path}: not a readable checkpoint ({e})") from e
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise ConfigError(f"{path}: not a tta train-segmenter checkpoint")
    if ckpt.get("arch") != arch or list(ckpt.get("classes", ())) != list(NAMES):
        raise ConfigError(f"{path}: weights of {ckpt.get('arch')!r} for classes {ckpt.get('classes')}, "
                          f"not {arch!r} for the 13 classes")
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as e:
        raise ConfigError(f"{path}: weights do not fit {arch}: {e}") from e


def size_arg(text: str) -> tuple[int, int]:
    h, _, w = text.lower().partition("x")
    if not (h.isdigit() and w.isdigit()) or int(h) % 8 or int(w) % 8:
        raise argparse.ArgumentTypeError(f"expected HxW with multiples of 8, e.g. 120x160; got {text!r}")
    return int(h), int(w)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tta train-segmenter", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=Path, metavar="DIR",
                     help="table1 data set root (tta sim dataset output or images/ + Table-1 colour labels/)")
    src.add_argument("--dataset", nargs=2, metavar=(DATASET_KINDS, "DIR"),
                     help="a data set in its published layout: table1, rugd (RUGD) or rellis3d (RELLIS-3D)")
    p.add_argument("--arch", choices=sorted(ARCHS), required=True)
    p.add_argument("-o", "--out", type=Path, required=True, help="ONNX file to write")
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--size", type=size_arg, default=(120, 160), help="training crop HxW (default 120x160)")
    p.add_argument("--export-size", type=size_arg, default=(240, 320),
                   help="export/calibration HxW; rugd, rellis3d: frames are resized to it at load")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=5e-3, help="peak learning rate (one-cycle AdamW)")
    p.add_argument("--limit", type=int, help="use at most this many training images (rugd, rellis3d: spread over "
                   "the split's video frames)")
    p.add_argument("--val-limit", type=int, default=40, help="validation images scored after each epoch")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--int8", action="store_true", help="write a static int8 QDQ model (onnxruntime.quantization)")
    p.add_argument("--fp32-out", type=Path, help="with --int8: also keep the fp32 model here")
    p.add_argument("--calibration-images", type=int, default=32)
    p.add_argument("--focus-p", type=float, default=0.5,
                   help="share of crops placed around a pixel of a rare class (0: plain random crops)")
    p.add_argument("--rare-share", type=float, default=0.01, help="a class under this pixel share is rare")
    p.add_argument("--init", type=Path, metavar="CKPT",
                   help="start from the weights of a --checkpoint file, or of an exported MODEL.onnx (fp32 or "
                   "int8), of the same --arch (continue or fine-tune)")
    p.add_argument("--checkpoint", type=Path, metavar="CKPT",
                   help="also write the trained torch weights here (for a later --init)")
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parsed options with ``kind`` and ``root`` set from ``--data DIR`` or ``--dataset KIND DIR``.

    An unknown KIND exits like any other usage error (status 2).
    """
    p = parser()
    a = p.parse_args(argv)
    a.kind, a.root = ("table1", a.data) if a.dataset is None else (a.dataset[0], Path(a.dataset[1]))
    if a.kind not in datasets.KINDS:
        p.error(f"argument --dataset: unknown kind {a.kind!r} (choose from {', '.join(datasets.KINDS)})")
    return a


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    try:
        return run(a)
    except ConfigError as e:
        log.error("%s", e)
        return 2


def run(a: argparse.Namespace) -> int:
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)
    layout = datasets.open_layout(a.kind, a.root)
    model = build(a.arch, N_CLASSES)
    if a.init is not None and a.init.suffix == ".onnx":
        calib, _ = datasets.load(layout, "train", 2 * a.batch, load_size(layout, a))
        blobs = torch.from_numpy(np.stack(calibration_blobs(calib, a.export_size)))
        load_onnx_weights(model, a.init, a.arch, blobs.split(a.batch))
        log.info("initialised from %s (%s)", a.init, describe(a.init))
    elif a.init is not None:
        load_checkpoint(model, a.init, a.arch)
    report = train(model, a, layout)
    if a.checkpoint is not None:
        a.checkpoint.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"arch": a.arch, "classes": list(NAMES), "epochs": a.epochs, "init": str(a.init or ""),
                    "state_dict": model.state_dict()}, a.checkpoint)
    meta = {"tta.classes": ",".join(NAMES), "tta.arch": a.arch, "tta.mean": json.dumps(data.MEAN),
            "tta.std": json.dumps(data.STD),
            "tta.train": json.dumps({"data": str(a.root), "dataset": a.kind, "epochs": a.epochs, "size": a.size,
                                     "seed": a.seed,
                                     "train_images": report["train_images"], "train_s": round(report["train_s"]),
                                     "final": report["history"][-1] if report["history"] else {}})}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        fp32 = a.fp32_out if (a.int8 and a.fp32_out) else (Path(tmp) / "fp32.onnx" if a.int8 else a.out)
        export_onnx(model.eval(), fp32, a.export_size, meta)
        if a.int8:
            calib, _ = datasets.load(layout, "train", a.calibration_images, load_size(layout, a))
            quantize_int8(fp32, a.out, calib, a.export_size, meta)
    log.info("wrote %s (%.2f MB) after %.0f s of training", a.out, a.out.stat().st_size / 1e6, report["train_s"])
    return 0


if __name__ == "__main__":
    setup_logging()
    raise SystemExit(main())
