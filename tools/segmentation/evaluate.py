"""``python -m tools.segmentation.evaluate --data DIR [--split test]``: accuracy of every model slot, of each
shipped model alone, of the nearest-colour prototype (the baseline), and of the density switch as a whole,
on a held-out split of images + Table-1 colour-coded labels. Prints a Markdown table (the paper's
Tables 3-6 layout: per-class IoU, mean IoU, pixel accuracy) and one JSON line.

``--perturb`` scores the same split after a seeded photometric perturbation (colour jitter, blur, noise
as in training; no geometric change), a robustness check the nearest-colour baseline is not built for.
``--robustness`` scores each slot under the shifts a real camera goes through and the training does not
make (:mod:`tools.segmentation.shifts`: gamma 0.6 / 1.6, hue +-15 deg, blur 1.5 px, JPEG 30, 20 % darker),
with the IoU of person, vehicle, mud and objects called out.

The switch is run as the service runs it: the test images in name order as one camera stream at
``--fps`` (frame time, not wall time, so the dwell is reproducible), each frame segmented by the tier
the previous output's density chose, with the default tunables.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

from common.classes import N_CLASSES, NAMES, density
from common.settings import SegmenterTunables
from services.runtime import setup_logging
from services.segmenter.settings import DEFAULT_MODEL, TIERS, ModelSpec, SegmenterSettings, SlotSpec, Tier
from services.segmenter.slots import SlotSet
from services.segmenter.switch import DensitySwitch
from tools.segmentation.data import Augment, load
from tools.segmentation.metrics import Scores, confusion, scores
from tools.segmentation.shifts import SHIFTS

log = logging.getLogger(__name__)
SHORT = ("sky", "veg", "obj", "pers", "pave", "veh", "mud", "house", "asph", "smooth", "rough", "v.rough", "grass")


def _cm() -> np.ndarray:
    return np.zeros((N_CLASSES, N_CLASSES + 1), np.int64)


def perturbed(images: list[np.ndarray], seed: int = 0) -> list[np.ndarray]:
    """Each image with training-style colour jitter, blur and noise, seeded by its position."""
    out = []
    for i, rgb in enumerate(images):
        aug = Augment(size=rgb.shape[:2], scale=(1.0, 1.0), flip_p=0.0)
        out.append(aug(rgb, np.zeros(rgb.shape[:2], np.uint8), np.random.default_rng([seed, i]))[0])
    return out


def member(m: ModelSpec) -> str:
    """A slot member's name in the tables: the file's stem, with its input size where that is not the
    default (the members of a multi-scale slot)."""
    default = ModelSpec.model_fields["input_size"].default
    if m.input_size is None or m.input_size == default:
        return m.path.stem
    return f"{m.path.stem}@{m.input_size[0]}x{m.input_size[1]}"


def evaluate(data: Path, split: str, fps: float = 3.0, limit: int | None = None,
             perturb: bool = False) -> dict[str, dict[str, object]]:
    images, labels = load(data, split, limit)
    if perturb:
        images = perturbed(images)
    params = SegmenterSettings().segmenter
    specs = params.resolved_slots()
    rows: dict[str, dict[str, object]] = {}
    proto = SlotSet.load({"sparse": SlotSpec(models=(ModelSpec(path=DEFAULT_MODEL, input_size=None, mean=None,
                                                                std=None),))})
    singles: dict[str, SlotSet] = {"prototype (nearest colour)": proto}
    for tier in TIERS:
        spec = specs[tier]
        if spec is not None and len(spec.models) == 1:
            singles[f"{member(spec.models[0])} ({tier} slot)"] = SlotSet.load({"sparse": spec}, params.threads)
        elif spec is not None:
            for m in spec.models:
                singles.setdefault(f"{member(m)} alone", SlotSet.load({"sparse": SlotSpec(models=(m,))}))
            singles[f"{' + '.join(member(m) for m in spec.models)} ({tier} slot)"] = SlotSet.load(
                {"sparse": spec}, params.threads)
    for name, slots in singles.items():
        if not slots.slots:
            log.warning("%s: not evaluated: %s", name, "; ".join(slots.problems))
            continue
        cm, ms = _cm(), []
        for rgb, lab in zip(images, labels, strict=True):
            r = slots.predict("sparse", rgb)
            cm += confusion(lab, r.classes)
            ms.append(r.latency_ms)
        rows[name] = _row(scores(cm), ms)
    rows["density switch (all slots)"] = _switch(SlotSet.load(specs, params.threads), images, labels, fps)
    return rows


#: Classes the robustness report names one by one.
CALLED_OUT = ("person", "vehicle", "mud", "objects")


def robustness(data: Path, split: str, limit: int | None = None) -> dict[str, dict[str, dict[str, object]]]:
    """Per slot (as configured) and per photometric shift of :data:`tools.segmentation.shifts.SHIFTS`:
    mIoU, pixel accuracy and the IoU of :data:`CALLED_OUT`, with "none" the images as they are."""
    images, labels = load(data, split, limit)
    params = SegmenterSettings().segmenter
    specs = params.resolved_slots()
    out: dict[str, dict[str, dict[str, object]]] = {}
    for tier in TIERS:
        spec = specs[tier]
        if spec is None:
            continue
        slots = SlotSet.load({"sparse": spec}, params.threads)
        if not slots.slots:
            log.warning("%s slot: not evaluated: %s", tier, "; ".join(slots.problems))
            continue
        rows: dict[str, dict[str, object]] = {}
        for shift, fn in {"none": None, **SHIFTS}.items():
            cm = _cm()
            for rgb, lab in zip(images, labels, strict=True):
                cm += confusion(lab, slots.predict("sparse", rgb if fn is None else fn(rgb)).classes)
            s = scores(cm)
            rows[shift] = {"mean_iou": s.mean_iou, "pixel_accuracy": s.pixel_accuracy,
                           **{c: s.iou[c] for c in CALLED_OUT}}
        out[tier] = rows
    return out


def robustness_markdown(res: dict[str, dict[str, dict[str, object]]]) -> str:
    lines = ["| slot | shift | mIoU | change | pixel acc | " + " | ".join(CALLED_OUT) + " |",
             "|" + "---|" * (5 + len(CALLED_OUT))]
    for tier, rows in res.items():
        base = float(rows["none"]["mean_iou"])  # type: ignore[arg-type]
        for shift, r in rows.items():
            m = float(r["mean_iou"])  # type: ignore[arg-type]
            cells = " | ".join("–" if np.isnan(float(r[c])) else f"{float(r[c]):.2f}" for c in CALLED_OUT)  # type: ignore[arg-type]
            lines.append(f"| {tier} | {shift} | {m:.3f} | {m - base:+.3f} | {float(r['pixel_accuracy']):.3f} | "  # type: ignore[arg-type]
                         f"{cells} |")
    return "\n".join(lines)


def _switch(slots: SlotSet, images: list[np.ndarray], labels: list[np.ndarray], fps: float) -> dict[str, object]:
    sw = DensitySwitch(SegmenterTunables())
    cm, ms, used = _cm(), [], dict.fromkeys(TIERS, 0)
    true_tiers: dict[Tier, int] = dict.fromkeys(TIERS, 0)
    for i, (rgb, lab) in enumerate(zip(images, labels, strict=True)):
        r = slots.predict(sw.tier, rgb)
        cm += confusion(lab, r.classes)
        ms.append(r.latency_ms)
        used[r.tier] += 1
        true_tiers[_tier_of(density(lab))] += 1
        sw.update(density(r.classes), i / fps)
    return {**_row(scores(cm), ms), "tier_frames": used, "tier_frames_by_true_density": true_tiers,
            "switches": sw.switches}


def _tier_of(d: float) -> Tier:
    t = SegmenterTunables()
    return "dense" if d > t.dense_above else "sparse" if d < t.sparse_below else "moderate"


def _row(s: Scores, ms: list[float]) -> dict[str, object]:
    return {"pixel_accuracy": s.pixel_accuracy, "mean_iou": s.mean_iou, "iou": s.iou, "pixels": s.pixels,
            "latency_ms_median": float(np.median(ms))}


def markdown(rows: dict[str, dict[str, object]]) -> str:
    head = "| model | " + " | ".join(SHORT) + " | mIoU | pixel acc | ms/frame |"
    lines = [head, "|" + "---|" * (len(SHORT) + 4)]
    for name, r in rows.items():
        iou = r["iou"]
        assert isinstance(iou, dict)
        cells = ["–" if np.isnan(iou[n]) else f"{iou[n]:.3f}" for n in NAMES]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {r['mean_iou']:.3f} | {r['pixel_accuracy']:.4f} | "
                     f"{r['latency_ms_median']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--fps", type=float, default=3.0, help="frame rate of the switch's stream [Hz]")
    p.add_argument("--limit", type=int)
    p.add_argument("--perturb", action="store_true", help="score photometrically perturbed images")
    p.add_argument("--robustness", action="store_true",
                   help="per slot, mIoU under each photometric shift of tools.segmentation.shifts (gamma 0.6 / 1.6, "
                        "hue +-15 deg, blur 1.5 px, JPEG 30, 20 %% darker)")
    a = p.parse_args(argv)
    if a.robustness:
        res = robustness(a.data, a.split, a.limit)
        sys.stdout.write(robustness_markdown(res) + "\n" + json.dumps({"data": str(a.data), "split": a.split,
                                                                       "robustness": res}) + "\n")
        return 0
    rows = evaluate(a.data, a.split, a.fps, a.limit, a.perturb)
    sys.stdout.write(markdown(rows) + "\n" + json.dumps({"data": str(a.data), "split": a.split, "perturb": a.perturb,
                                                         "rows": rows}) + "\n")
    return 0


if __name__ == "__main__":
    setup_logging()
    raise SystemExit(main())
