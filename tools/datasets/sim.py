"""``python -m tools.datasets.sim --n N -o DIR [--seed S] [--course lanes|blocks|both] [--style ...]``
(also ``tta sim dataset``): a semantic-segmentation data set rendered from the simulated courses, split
train/val/test 70/15/15 (as the paper).

Sample ``i`` is a camera image from a random pose near the route (a random point of the lap, up to 0.8 m
to either side, heading within +-30 deg of the route's, one of the vehicle's cameras at random) at a
random time (so the person and the lighting vary); with ``--course both`` (the default) even samples come
from the first course and odd ones from the second. In the photometric style (the default) every sample
has its own run appearance (materials, textures, sun, sky: ``photometric.draw_look``) and frame exposure
(domain randomisation); one sample in five looks at the walking person and one in ten at a mud patch,
from 2-8 m.
Everything about sample ``i`` depends only on ``(seed, i)``. Layout::

    DIR/manifest.json                     seed, counts, ids per split, class pixel shares, colours
    DIR/{train,val,test}/images/NNNNNN.png   RGB
    DIR/{train,val,test}/labels/NNNNNN.png   label image, Table 1 colour code (common.classes.colorize)

``NNNNNN`` is the sample index ``i``. Decode a label image with ``common.classes.labels_from_colors``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from common.classes import COLORS_RGB, N_CLASSES, NAMES, TerrainClass, colorize
from common.errors import ConfigError
from services.runtime import setup_logging
from services.sim.camera import CameraFrame, render
from services.sim.photometric import draw_exposure, draw_look
from services.sim.rig import Rig
from services.sim.route import ride_pose
from services.sim.settings import MOUNT_YAW_DEG, SimParams

log = logging.getLogger(__name__)

SPLITS = (("train", 0.70), ("val", 0.15), ("test", 0.15))
#: Largest lateral offset from the route [m], heading offset [rad] and time [s] of a sample.
MAX_OFFSET_M = 0.8
MAX_YAW_RAD = math.radians(30.0)
MAX_TIME_S = 600.0


def split_counts(n: int) -> dict[str, int]:
    """Samples per split: train and val rounded from 70 % and 15 %, test the rest."""
    train, val = round(0.70 * n), round(0.15 * n)
    return {"train": train, "val": val, "test": n - train - val}


def split_of(n: int, seed: int) -> list[str]:
    """The split of every sample index ``0..n-1``: a seeded shuffle cut by :func:`split_counts`."""
    order = np.random.default_rng([seed, 8]).permutation(n)
    names = [name for name, count in split_counts(n).items() for _ in range(count)]
    out = [""] * n
    for pos, i in enumerate(order):
        out[int(i)] = names[pos]
    return out


#: Share of the photometric samples that look at the walking person, and at a mud patch (2-8 m away).
PERSON_VIEW_SHARE = 0.2
MUD_VIEW_SHARE = 0.1


def sample(rig: Rig, seed: int, i: int, randomise: bool = True) -> CameraFrame:
    """Render sample ``i``: a pose and time drawn from ``[seed, 7, i]``; in the photometric style, with
    ``randomise``, its own look and exposure (``[seed, 9, i]``) and sometimes a view of the person or of
    a mud patch."""
    rng = np.random.default_rng([seed, 7, i])
    s, off, dyaw, t = (rng.uniform(0.0, rig.vehicle.lap.length_m), rng.uniform(-MAX_OFFSET_M, MAX_OFFSET_M),
                       rng.uniform(-MAX_YAW_RAD, MAX_YAW_RAD), rng.uniform(0.0, MAX_TIME_S))
    camera = str(rng.choice(rig.params.camera.names))
    look, exposure = rig.look, None
    if look is not None and randomise:
        r2 = np.random.default_rng([seed, 9, i])
        look, exposure = draw_look(r2), draw_exposure(r2, float(r2.uniform(0.0, 1.0)))
        u = r2.random()
        mud = _mud(rig)
        if u < PERSON_VIEW_SHARE:
            s, off, dyaw, camera = _view_of(rig, rig.world.person_xy(t), r2)
        elif u < PERSON_VIEW_SHARE + MUD_VIEW_SHARE and mud:
            s, off, dyaw, camera = _view_of(rig, mud[int(r2.integers(len(mud)))], r2)
    x, y, yaw = rig.vehicle.lap.planar(s)
    base = ride_pose(rig.vehicle.ride, rig.vehicle.geom, x - off * math.sin(yaw), y + off * math.cos(yaw), yaw + dyaw)
    rig.scene.set_time(t)
    return render(rig.scene, base @ rig.T_base_camera[camera], rig.camera, rng, rig.brightness(t), with_depth=False,
                  look=look, exposure=exposure)


def _view_of(rig: Rig, target: tuple[float, float], rng: np.random.Generator) -> tuple[float, float, float, str]:
    """A point of the lap 2-8 m from ``target`` (x, y) (the nearest to 5 m when none is), and the heading
    offset that turns a random camera towards it: (s, lateral offset, yaw offset, camera)."""
    px, py = target
    lap = rig.vehicle.lap
    cand = np.linspace(0.0, lap.length_m, 400, endpoint=False)
    xy = np.array([lap.planar(float(c))[:2] for c in cand])
    dist = np.hypot(xy[:, 0] - px, xy[:, 1] - py)
    ok = np.flatnonzero((dist >= 2.0) & (dist <= 8.0))
    k = int(rng.choice(ok)) if len(ok) else int(np.argmin(np.abs(dist - 5.0)))
    s = float(cand[k])
    x, y, yaw = lap.planar(s)
    camera = str(rng.choice(rig.params.camera.names))
    bearing = math.atan2(py - y, px - x)
    want = bearing - math.radians(MOUNT_YAW_DEG[camera]) + rng.uniform(-0.3, 0.3)
    dyaw = (want - yaw + math.pi) % (2 * math.pi) - math.pi
    return s, 0.0, dyaw, camera


def _mud(rig: Rig) -> list[tuple[float, float]]:
    """Centres of the world's mud patches."""
    return [((p.rect.x0 + p.rect.x1) / 2, (p.rect.y0 + p.rect.y1) / 2) for p in rig.world.patches()
            if p.cls == TerrainClass.MUD]


def _write_png(path: Path, rgb: NDArray[np.uint8]) -> None:
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise ConfigError(f"cannot write {path}")


def write_dataset(out: Path, n: int, seed: int = 0, params: SimParams | None = None,
                  course: Literal["lanes", "blocks", "both"] = "both") -> dict[str, Any]:
    """Render ``n`` samples into ``out`` (created); returns the manifest (also written as manifest.json).
    ``params`` (default: the simulator's, with ``seed``) sets the camera and its style; with ``course``
    "both" even samples come from the first course and odd ones from the second."""
    if n < 1:
        raise ConfigError(f"--n must be at least 1, got {n}")
    params = params if params is not None else SimParams(seed=seed)
    names = ("lanes", "blocks") if course == "both" else (course,)
    rigs = [Rig(params.model_copy(update={"course": c})) for c in names]
    splits = split_of(n, seed)
    for name, _ in SPLITS:
        for kind in ("images", "labels"):
            (out / name / kind).mkdir(parents=True, exist_ok=True)
    pixels = np.zeros(N_CLASSES, np.int64)
    ids: dict[str, list[int]] = {name: [] for name, _ in SPLITS}
    for i in range(n):
        frame = sample(rigs[i % len(rigs)], seed, i)
        _write_png(out / splits[i] / "images" / f"{i:06d}.png", frame.rgb)
        _write_png(out / splits[i] / "labels" / f"{i:06d}.png", colorize(frame.class_ids))
        pixels += np.bincount(frame.class_ids.ravel(), minlength=N_CLASSES)[:N_CLASSES]
        ids[splits[i]].append(i)
    manifest = {
        "generator": "tools.datasets.sim", "seed": seed, "n": n, "courses": list(names),
        "style": params.camera.style,
        "counts": {k: len(v) for k, v in ids.items()}, "ids": ids,
        "image_size": [params.camera.width_px, params.camera.height_px],
        "classes": list(NAMES), "colors_rgb": [list(c) for c in COLORS_RGB],
        "class_pixel_share": {name: float(pixels[k] / pixels.sum()) for k, name in enumerate(NAMES)},
        "world_resolution_m": params.world_resolution_m,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def main(argv: Sequence[str] | None = None) -> int:
    """Write the data set; returns the exit code (0 done, 2 bad arguments or unwritable output)."""
    parser = argparse.ArgumentParser(prog="python -m tools.datasets.sim", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, required=True, help="number of samples")
    parser.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of the world and of the poses (default 0)")
    parser.add_argument("--course", default="both", choices=("lanes", "blocks", "both"),
                        help="the simulator's course(s) (default both, alternating)")
    parser.add_argument("--style", default="photometric", choices=("photometric", "flat"),
                        help="camera rendering (default photometric, randomised per sample)")
    parser.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        params = SimParams(seed=args.seed, camera={"style": args.style})
        manifest = write_dataset(args.out, args.n, args.seed, params, args.course)
    except (ConfigError, OSError, ValidationError) as e:
        log.error("dataset: %s", e)
        return 2
    log.info("dataset of %d samples in %s: %s", args.n, args.out, manifest["counts"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
