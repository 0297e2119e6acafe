"""``tta map FILE... -o OUT``: map recorded point clouds offline into one elevation map.

Reads every scan of every file (formats: ``tools/readers/``), integrates them all with
the mapper's own map builder (``services.mapper.core.MapBuilder``, the code the mapper service runs) and writes

- ``OUT.npz``: every layer as a float32 (nx, ny) array under its name, plus ``resolution`` [m],
  ``origin`` (centre of cell [0, 0], [m]), ``shape`` (nx, ny), ``frame_id`` and ``layers`` (the names);
- ``OUT_png/<layer>.png``: one colour-mapped top view per layer (+x up, +y left, unknown transparent).

``OUT`` may end in ``.npz``; the PNG folder is then named after the stem. Without ``--length`` the map
covers the data's xy extent; without ``--center`` it is centred on the data.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.elevation import ElevationParams
from common.errors import InvalidInput, TerrainError
from common.geometry import GridGeometry
from common.gridmap import render_png
from common.messages import PointCloud
from services.mapper.core import MapBuilder
from services.mapper.pipeline import Measurement, from_cloud
from services.mapper.settings import MapperParams
from services.runtime import setup_logging
from tools.readers import Scan, read_scans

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


def fit_geometry(bounds_xy: tuple[float, float, float, float], resolution_m: float) -> GridGeometry:
    """A lattice-aligned grid covering ``(xmin, ymin, xmax, ymax)`` [m] with one cell to spare each side."""
    xmin, ymin, xmax, ymax = bounds_xy
    length = (xmax - xmin + 2 * resolution_m, ymax - ymin + 2 * resolution_m)
    return GridGeometry.centered(((xmin + xmax) / 2, (ymin + ymax) / 2), length, resolution_m)


def map_scans(scans: Iterable[Scan], resolution_m: float = 0.05, length_m: tuple[float, float] | None = None,
              center_xy_m: tuple[float, float] | None = None, params: MapperParams | None = None
              ) -> tuple[GridGeometry, dict[str, NDArray[np.float32]]]:
    """Integrate recorded scans into one map with the mapper's :class:`MapBuilder`. Without
    ``length_m``/``center_xy_m`` the map is fitted to the data's xy extent. Non-finite points are
    dropped. Returns the grid and all layers (base layers and features).

    The work happens in a local frame whose origin is the first scan's position (on the cell lattice),
    so georeferenced data (coordinates near 1e6 m) keeps millimetre precision in float32. A scan whose
    sensor position is unknown (``sensor_origin_known`` False: airborne tiles) gets the vertical range
    noise for every point and no ray clearing.
    """
    scans = list(scans)
    if not scans:
        raise InvalidInput("scans", "no points to map", "empty")
    base = params or MapperParams(nonfinite_points="drop", max_points=2**62)
    offset = np.round(np.asarray(scans[0].T_odom_sensor, np.float64)[:2, 3] / resolution_m) * resolution_m
    measurements = [(s, m) for s in scans if len((m := _local_measurement(s, offset, base)).points)]
    if not measurements:
        raise InvalidInput("scans", "no points to map", "empty")
    local_center = None if center_xy_m is None else (center_xy_m[0] - offset[0], center_xy_m[1] - offset[1])
    if length_m is None or local_center is None:
        allp = np.concatenate([m.points[:, :2] for _, m in measurements])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        fit = fit_geometry((float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])), resolution_m)
        length_m = length_m or fit.length_m
        local_center = local_center or fit.center_xy_m
    length_m = (round(length_m[0] / resolution_m) * resolution_m, round(length_m[1] / resolution_m) * resolution_m)
    elevation = ElevationParams.model_validate({**base.elevation.model_dump(), "resolution_m": resolution_m,
                                                "length_m": length_m})
    builder = MapBuilder(base.model_copy(update={"elevation": elevation}), local_center)
    for s, m in measurements:
        builder.integrate(m, "file", s.stamp_ns, 0.0)
    layers = builder.layers(0.0)
    g = builder.map.geom
    geom = GridGeometry(g.resolution_m, g.shape, (g.origin_xy_m[0] + offset[0], g.origin_xy_m[1] + offset[1]),
                        g.frame_id)
    return geom, layers


def _local_measurement(s: Scan, offset: NDArray[np.float64], p: MapperParams) -> Measurement:
    T = np.array(s.T_odom_sensor, np.float64)
    T[:2, 3] -= offset
    cloud = PointCloud(stamp_ns=s.stamp_ns, frame_id=s.sensor, sensor=s.sensor, kind=s.kind,
                       points=np.asarray(s.points, np.float32), T_odom_sensor=T)
    m = from_cloud(cloud, p)
    if not s.sensor_origin_known:
        return Measurement(m.points, np.full(len(m.points), p.lidar_range_sigma_m**2, np.float32), None, m.kind)
    return m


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
    np.savez_compressed(npz, **arrays)  # type: ignore[arg-type]  # numpy types **kwds as allow_pickle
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

    setup_logging()
    sys.exit(main())
