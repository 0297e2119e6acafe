"""``tta eval``: accuracy tables against ground truth, side by side with the paper's Tables 7 and 8."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from services.segmenter.settings import SegmenterParams
from services.sim.world import make_world
from tools.evaluation.harness import evaluate

#: Beycimen et al., Table 7, near field: LiDAR only vs LiDAR + stereo (fused) MAE. ``step_4n_cm`` is the
#: paper's step (to the 4-neighbours); ``step_cm`` the published ``step_m`` (the step window's range).
PAPER_TABLE7_NEAR = {"step_cm": (1.20, 0.62), "step_4n_cm": (1.20, 0.62), "roughness_cm": (0.80, 0.34),
                     "slope_deg": (1.00, 0.50)}


def table7(res: dict[str, Any]) -> str:
    bins = res["lidar"]["bins_m"]
    labels = [f"{bins[i]:g}-{bins[i + 1]:g} m" for i in range(len(bins) - 1)]
    lines = ["MAE by range from the robot (LiDAR only | LiDAR + stereo); paper, near field: LiDAR | fused",
             f"{'feature':14s}" + "".join(f"{lab:>18s}" for lab in labels) + f"{'paper near':>16s}"]
    for feat, (p_lidar, p_fused) in PAPER_TABLE7_NEAR.items():
        lines.append(_row(feat, res["lidar"]["mae"][feat], res["lidar_stereo"]["mae"][feat])
                     + f"{p_lidar:8.2f} | {p_fused:5.2f}")
        if "reference" in res["lidar"]:  # the plain per-cell mean of the same points, same cells
            lines.append(_row("  plain mean", res["lidar"]["reference"]["mae"][feat],
                              res["lidar_stereo"]["reference"]["mae"][feat]))
    if "lidar_pairs" in res:
        lines.append("LiDAR + stereo pairs through the mapper's matcher | its plain mean:")
        for feat in PAPER_TABLE7_NEAR:
            lines.append(_row(feat, res["lidar_pairs"]["mae"][feat], res["lidar_pairs"]["reference"]["mae"][feat]))
    if "lidar_static" in res:
        lines.append(f"standing still ({res['static_duration_s']:g} s at {res['start_s_m']:g} m):")
        for feat in PAPER_TABLE7_NEAR:
            lines.append(_row(feat, res["lidar_static"]["mae"][feat], res["lidar_stereo_static"]["mae"][feat]))
            lines.append(_row("  plain mean", res["lidar_static"]["reference"]["mae"][feat],
                              res["lidar_stereo_static"]["reference"]["mae"][feat]))
        if "lidar_pairs_static" in res:
            lines.append("standing still, LiDAR + stereo pairs | its plain mean:")
            for feat in PAPER_TABLE7_NEAR:
                lines.append(_row(feat, res["lidar_pairs_static"]["mae"][feat],
                                  res["lidar_pairs_static"]["reference"]["mae"][feat]))
    if "same_cells" in res:
        lines.append(same_cells_table(res["same_cells"]))
    for key in ("tiers",):
        if key in res["lidar"]:
            lines.append(f"{'segmenter tiers (frames)':28s} {res['lidar'][key]} | {res['lidar_stereo'][key]}")
    for key in ("coverage", "traversability_agreement"):
        a, b = res["lidar"][key], res["lidar_stereo"][key]
        lines.append(f"{key:28s} {a if a is None else round(a, 3)!s:>8} | {b if b is None else round(b, 3)!s:>8}")
    lines.append(agreement_by_class(res))
    return "\n".join(lines)


def same_cells_table(same: dict[str, Any]) -> str:
    """Each camera run against the LiDAR alone on the cells both know (``harness.evaluate``), and the
    cells only the camera run knows: its MAE there and their share of its cells."""
    lines = []
    for name, s in same.items():
        bins = s["bins_m"]
        labels = [f"{bins[i]:g}-{bins[i + 1]:g} m" for i in range(len(bins) - 1)]
        common, only = s["cells"]["common"], s["cells"]["other_only"]
        share = [o / max(c + o, 1) for c, o in zip(common, only, strict=True)]
        lines.append(f"{name} against the LiDAR alone on the cells both know (LiDAR alone | {name}); "
                     f"right, where only {name} knows: its MAE (share of its cells)")
        lines.append(f"{'feature':14s}" + "".join(f"{lab:>18s}" for lab in labels) + "   "
                     + "".join(f"{lab:>14s}" for lab in labels))
        for feat, base in s["mae"]["base"].items():
            lines.append(_row(feat, base, s["mae"]["other"][feat]) + "   " + "".join(
                f"{m:7.2f} ({f:3.0%})" for m, f in zip(s["mae"]["other_only"][feat], share, strict=True)))
    return "\n".join(lines)


#: The classes whose appearance changes what the geometry says (docs/accuracy.md).
APPEARANCE_CLASSES = ("mud", "vegetation", "person", "low_grass", "asphalt_road")


def agreement_by_class(res: dict[str, Any]) -> str:
    """Traversability agreement with the truth (t > 0.5 on the same side) on the cells of each true
    class: the fused map and its geometric score alone, LiDAR only | LiDAR + stereo."""
    lines = ["traversability agreement by true class: fused, geometric alone (LiDAR only | LiDAR + stereo)"]
    a, b = res["lidar"].get("agreement_by_class", {}), res["lidar_stereo"].get("agreement_by_class", {})
    for name in APPEARANCE_CLASSES:
        x, y = a.get(name), b.get(name)
        if x is None and y is None:
            continue
        cells = (x or y or {}).get("cells", 0)
        fx, gx = (x["fused"], x["geometric"]) if x else (float("nan"), float("nan"))
        fy, gy = (y["fused"], y["geometric"]) if y else (float("nan"), float("nan"))
        lines.append(f"  {name:14s} {fx:6.3f} {gx:6.3f} | {fy:6.3f} {gy:6.3f}   ({cells} cells)")
    return "\n".join(lines)


def _row(name: str, a: list[float], b: list[float]) -> str:
    return f"{name:14s}" + "".join(f"{x:8.2f} | {y:7.2f}" for x, y in zip(a, b, strict=True))


def table8(res: dict[str, Any], seed: int) -> str:
    nominal = {p.name: p for p in make_world(res.get("course", "lanes"), seed).patches()}
    lines = ["Per patch: nominal | true on the map grid | LiDAR | LiDAR + stereo "
             "(step = p95 of step_m, roughness and slope = medians over the patch)",
             f"{'patch':18s} {'step cm':>32s} {'roughness cm':>32s} {'slope deg':>32s}"]
    for name in sorted(set(res["lidar"]["patches"]) | set(res["lidar_stereo"]["patches"])):
        a, b = res["lidar"]["patches"].get(name, {}), res["lidar_stereo"]["patches"].get(name, {})
        p = nominal[name]
        row = f"{name:18s}"
        for feat, nom in (("step_cm", 100 * p.step_m), ("roughness_cm", 100 * p.roughness_m),
                          ("slope_deg", p.slope_deg)):
            true = b.get("true_" + feat, a.get("true_" + feat, float("nan")))
            row += f" {nom:7.2f} {true:7.2f} {a.get(feat, float('nan')):7.2f} {b.get(feat, float('nan')):7.2f}"
        lines.append(row)
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tta eval", description=__doc__)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds of driving per run")
    ap.add_argument("--start", type=float, default=19.0, help="start on the lap [m driven]")
    ap.add_argument("--live", action="store_true",
                    help="start the whole system (tta up) with the simulator and score the maps it publishes, "
                         "in real time; default: the same processing in simulated time, in this process")
    ap.add_argument("--static", type=float, default=10.0, metavar="S",
                    help="also stand still for S simulated seconds at the start (0: skip)")
    ap.add_argument("--sensor-height", type=float, metavar="M",
                    help="the LiDAR mast's height, 0.5-1.5 m (default: the simulator's 0.8 m)")
    ap.add_argument("--pairs", action="store_true",
                    help="also run LiDAR + the cameras' rectified stereo pairs through the mapper's own matcher")
    ap.add_argument("--course", choices=["lanes", "blocks"], default="lanes",
                    help="the simulator's course: lanes (the first) or blocks (the second, docs/simulator.md)")
    ap.add_argument("--model", type=Path, metavar="ONNX",
                    help="one segmentation model for every slot (e.g. models/prototype.onnx, the nearest-colour "
                         "lookup); default: the segmenter's configured slots and density switch")
    ap.add_argument("--camera", choices=["photometric", "flat"],
                    help="the simulated cameras' images: photometric (what the shipped networks are trained on) "
                         "or flat label colours (the nearest-colour prototype's exact case); default: the "
                         "simulator's")
    a = ap.parse_args(argv)
    if a.sensor_height is not None and not 0.5 <= a.sensor_height <= 1.5:
        ap.error("--sensor-height must be within 0.5-1.5 m")
    segmenter = SegmenterParams(model_path=a.model.resolve()) if a.model else None
    if a.live:
        from tools.evaluation.live import run_live

        res: dict[str, Any] = {"mode": "live", "seed": a.seed, "duration_s": a.duration, "start_s_m": a.start}
        for name, depth in (("lidar", False), ("lidar_stereo", True)):
            res[name] = run_live(a.seed, a.duration, a.start, depth,
                                 {"TTA_SEGMENTER__MODEL_PATH": str(a.model.resolve())} if a.model else None)
    else:
        res = evaluate(a.seed, a.duration, a.start, segmenter, a.course, a.static, a.pairs, a.sensor_height,
                       a.camera)
    sys.stdout.write(table7(res) + "\n\n" + table8(res, a.seed) + "\n" + json.dumps(res) + "\n")
    return 0
