"""``tta map FILE... -o OUT``: map recorded point clouds offline into one elevation map.

Reads every scan of every file (formats: ``services/mapper/readers.py``), integrates them all with
the mapper's probabilistic core (``services.mapper.pipeline.map_scans``) and writes

- ``OUT.npz``: every layer as a float32 (nx, ny) array under its name, plus ``resolution`` [m],
  ``origin`` (centre of cell [0, 0], [m]), ``shape`` (nx, ny), ``frame_id`` and ``layers`` (the names);
- ``OUT_png/<layer>.png``: one colour-mapped top view per layer (+x up, +y left, unknown transparent).

``OUT`` may end in ``.npz``; the PNG folder is then named after the stem. Without ``--length`` the map
covers the data's xy extent; without ``--center`` it is centred on the data.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.errors import TerrainError
from common.geometry import GridGeometry
from common.gridmap import render_png
from services.mapper.pipeline import map_scans
from services.mapper.readers import Scan, read_scans

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapOutput:
    """What ``run_map`` wrote."""

    npz: Path
    png_dir: Path
    geometry: GridGeometry
    layers: dict[str, NDArray[np.float32]]
    n_scans: int
    n_points: int


def output_paths(out: Path) -> tuple[Path, Path]:
    """``(OUT.npz, OUT_png/)`` for ``-o OUT`` (a trailing ``.npz`` is not doubled)."""
    base = out.with_suffix("") if out.suffix.lower() == ".npz" else out
    return base.with_name(base.name + ".npz"), base.with_name(base.name + "_png")


def write_map(npz: Path, png_dir: Path, geom: GridGeometry, layers: dict[str, NDArray[np.float32]]) -> None:
    """Write the layers and the geometry as one .npz and one PNG per layer."""
    npz.parent.mkdir(parents=True, exist_ok=True)
    png_dir.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, NDArray[Any]] = {
        "resolution": np.asarray(geom.resolution_m, np.float64), "origin": np.asarray(geom.origin_xy_m, np.float64),
        "shape": np.asarray(geom.shape, np.int64), "frame_id": np.asarray(geom.frame_id),
        "layers": np.asarray(list(layers))}
    clash = set(arrays) & set(layers)
    if clash:
        raise ValueError(f"layer name(s) {sorted(clash)} collide with the npz metadata keys")
    arrays.update({k: np.asarray(v, np.float32) for k, v in layers.items()})
    np.savez_compressed(npz, **arrays)
    for name, layer in layers.items():
        (png_dir / f"{name}.png").write_bytes(render_png(layer, name))


def run_map(files: Sequence[Path], out: Path, resolution_m: float = 0.05, length_m: tuple[float, float] | None = None,
            center_xy_m: tuple[float, float] | None = None) -> MapOutput:
    """Read ``files``, map every scan, write ``OUT.npz`` and ``OUT_png/``.

    :raises ConfigError: on an unknown format or a missing file; :raises InvalidInput: on unreadable
        content or no points at all.
    """
    scans: list[Scan] = []
    for f in files:
        scans.extend(read_scans(f))
    n_points = sum(len(s.points) for s in scans)
    log.info("mapping %d scan(s), %d points, at %.3f m", len(scans), n_points, resolution_m)
    geom, layers = map_scans(scans, resolution_m, length_m, center_xy_m)
    npz, png_dir = output_paths(out)
    write_map(npz, png_dir, geom, layers)
    log.info("wrote %s (%d x %d cells, origin %s) and %d PNGs in %s", npz, *geom.shape, geom.origin_xy_m,
             len(layers), png_dir)
    return MapOutput(npz, png_dir, geom, layers, len(scans), n_points)


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a value > 0, got {text}")
    return value


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tta map", description="Map recorded point clouds into one elevation map "
                                "(.npy .npz .pcd .ply .las .laz .pcap .bag .db3 .mcap, or a rosbag2 folder).")
    p.add_argument("files", nargs="+", type=Path, metavar="FILE")
    p.add_argument("-o", "--output", required=True, type=Path, metavar="OUT",
                   help="writes OUT.npz (layers + geometry) and OUT_png/<layer>.png")
    p.add_argument("--resolution", type=_positive, default=0.05, help="cell size [m] (default 0.05)")
    p.add_argument("--length", type=_positive, nargs=2, metavar=("X", "Y"),
                   help="map size along x and y [m] (default: fit the data)")
    p.add_argument("--center", type=float, nargs=2, metavar=("X", "Y"),
                   help="map centre in odom [m] (default: the data's)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tta map``; returns the exit status (0 ok, 1 bad input, 2 bad arguments)."""
    a = parser().parse_args(argv)
    try:
        run_map(a.files, a.output, a.resolution, tuple(a.length) if a.length else None,
                tuple(a.center) if a.center else None)
    except TerrainError as e:
        log.error("tta map: %s", e)
        return 1
    return 0


if __name__ == "__main__":
    import sys

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    sys.exit(main())
