"""Recorded range data -> :class:`Scan` objects, one reader per file format.

``read_scans(path)`` picks the reader from the file name: ``.npy``/``.npz`` (here), ``.pcd``, ``.ply``,
``.las``/``.laz``, VLP-16 ``.pcap`` and ROS bags ``.bag``/``.db3``/``.mcap`` (``services/mapper/formats/``).
Every reader drops non-finite points (PCD and PointCloud2 use NaN for "no return"), gives
``stamp_ns = 0`` where the file carries no time and an identity ``T_odom_sensor`` where it carries no
pose, and raises :class:`InvalidInput` naming the path for a file it cannot use (:class:`ConfigError`
for an unknown extension or a missing optional package).
"""

from __future__ import annotations

import logging
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from common.errors import ConfigError, InvalidInput, TerrainError
from common.geometry import check_rigid

log = logging.getLogger(__name__)

ScanKind = Literal["lidar", "stereo", "depth"]


@dataclass(frozen=True, eq=False)
class Scan:
    """One range measurement: points in the sensor frame plus the sensor pose at capture.

    Per-point attributes are None or have one entry per point. Arrays are converted on construction
    (points to C-contiguous float32, the pose to float64) and checked: :class:`InvalidInput` on a
    wrong shape, a non-finite point or a pose that is not rigid.
    """

    points: NDArray[np.float32]
    """(N, 3) [m] in the sensor frame ``frame_id``."""
    T_odom_sensor: NDArray[np.float64]
    """(4, 4) pose of ``frame_id`` in ``odom`` (identity when the file has no pose)."""
    kind: ScanKind = "lidar"
    stamp_ns: int = 0
    """Capture time [ns]; 0 when the file carries none."""
    sensor: str = "file"
    """Stream name: the file stem, or the topic for bags."""
    frame_id: str = "sensor"
    intensity: NDArray[np.float32] | None = None
    """(N,) return strength in the file's units."""
    ring: NDArray[np.uint8] | None = None
    """(N,) laser ring (0 = lowest beam), for spinning LiDARs."""
    time_offset_s: NDArray[np.float64] | None = None
    """(N,) per-point time relative to ``stamp_ns`` [s]."""
    classification: NDArray[np.uint8] | None = None
    """(N,) ASPRS class (2 = ground) for LAS/LAZ."""
    sensor_origin_known: bool = True
    """False when ``T_odom_sensor`` only places the data (LAS/LAZ tiles): its translation is then no
    sensor position, so it must not serve as a ray origin (visibility clearing) or a range origin."""

    def __post_init__(self) -> None:
        pts = np.ascontiguousarray(self.points, np.float32)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InvalidInput(f"scan {self.sensor}", f"points shape {pts.shape}, expected (N, 3)", "shape")
        if not np.isfinite(pts).all():
            raise InvalidInput(f"scan {self.sensor}", "non-finite points", "nonfinite")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "T_odom_sensor", check_rigid(self.T_odom_sensor, f"scan {self.sensor} T_odom_sensor"))
        for name, dtype in (("intensity", np.float32), ("ring", np.uint8), ("time_offset_s", np.float64),
                            ("classification", np.uint8)):
            value = getattr(self, name)
            if value is None:
                continue
            a = np.ascontiguousarray(value, dtype)
            if a.shape != (pts.shape[0],):
                raise InvalidInput(f"scan {self.sensor}", f"{name} shape {a.shape}, expected ({pts.shape[0]},)",
                                   "shape")
            object.__setattr__(self, name, a)


def finite_rows(points: NDArray[np.floating]) -> NDArray[np.bool_]:
    """(N,) mask of the rows of (N, 3) ``points`` that are finite."""
    mask: NDArray[np.bool_] = np.isfinite(points).all(axis=1)
    return mask


def pose_from(translation: tuple[float, float, float] | NDArray[np.floating],
              quaternion_wxyz: tuple[float, float, float, float] | NDArray[np.floating] = (1.0, 0.0, 0.0, 0.0)
              ) -> NDArray[np.float64]:
    """(4, 4) transform from a translation [m] and a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in quaternion_wxyz)
    n = (w * w + x * x + y * y + z * z) ** 0.5
    if not n > 0:
        raise InvalidInput("quaternion", f"{(w, x, y, z)} has no direction", "pose")
    w, x, y, z = w / n, x / n, y / n, z / n
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                 [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                 [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = np.asarray(translation, np.float64)
    return T


def _xyz(a: NDArray[np.generic], path: Path, what: str) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """The finite x, y, z rows of an (N, >=3) array, and the (N,) mask of those rows."""
    if a.ndim != 2 or a.shape[1] < 3 or not np.issubdtype(a.dtype, np.number):
        raise InvalidInput(str(path), f"{what} has shape {a.shape} dtype {a.dtype}, expected numeric (N, >=3)", "shape")
    pts = a[:, :3].astype(np.float32)
    keep = finite_rows(pts)
    return pts[keep], keep


def read_npy(path: Path) -> Iterator[Scan]:
    """``.npy``: one (N, >=3) array, the first three columns x, y, z [m]; identity pose."""
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise InvalidInput(str(path), f"not a readable .npy file ({e})", "format") from e
    yield Scan(_xyz(a, path, "the array")[0], np.eye(4), sensor=path.stem, frame_id=path.stem)


def read_npz(path: Path) -> Iterator[Scan]:
    """``.npz``: key ``points`` (else the first array) (N, >=3); optional ``T_odom_sensor`` (4, 4),
    ``stamp_ns`` and ``intensity`` (N,)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise InvalidInput(str(path), f"not a readable .npz file ({e})", "format") from e
    if not arrays:
        raise InvalidInput(str(path), "the archive holds no array", "empty")
    key = "points" if "points" in arrays else next(iter(arrays))
    pts, keep = _xyz(arrays[key], path, f"'{key}'")
    intensity = arrays.get("intensity")
    T = arrays.get("T_odom_sensor", np.eye(4))
    stamp = int(arrays["stamp_ns"]) if "stamp_ns" in arrays else 0
    try:
        yield Scan(pts, T, stamp_ns=stamp, sensor=path.stem, frame_id=path.stem,
                   intensity=None if intensity is None else np.asarray(intensity).ravel()[keep])
    except InvalidInput as e:
        raise InvalidInput(str(path), str(e), e.kind) from e


def _readers() -> dict[str, Callable[[Path], Iterator[Scan]]]:
    from services.mapper.formats import las, pcap, pcd, ply, rosbag

    return {".npy": read_npy, ".npz": read_npz, ".pcd": pcd.read_pcd, ".ply": ply.read_ply,
            ".las": las.read_las, ".laz": las.read_las, ".pcap": pcap.read_pcap,
            ".bag": rosbag.read_bag, ".db3": rosbag.read_bag, ".mcap": rosbag.read_bag}


def read_scans(path: str | Path) -> Iterator[Scan]:
    """Every scan in a recorded file, in file order.

    :param path: a ``.npy``, ``.npz``, ``.pcd``, ``.ply``, ``.las``, ``.laz``, ``.pcap``, ``.bag``,
        ``.db3`` or ``.mcap`` file, or a rosbag2 folder (holding ``metadata.yaml``).
    :raises ConfigError: on an unknown extension, a missing path or a missing optional package.
    :raises InvalidInput: on a file whose content cannot be read (the message names the path).
    """
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: no such file or folder")
    suffix = ".db3" if p.is_dir() else p.suffix.lower()
    readers = _readers()
    if suffix not in readers:
        raise ConfigError(f"{p}: unknown point-cloud format {p.suffix!r}; known: {', '.join(sorted(readers))}")
    count = 0
    try:
        for scan in readers[suffix](p):
            count += 1
            yield scan
    except TerrainError:
        raise
    except (OSError, ValueError, KeyError, IndexError) as e:  # a malformed file deep inside a parser
        raise InvalidInput(str(p), f"cannot read ({type(e).__name__}: {e})", "format") from e
    log.info("%s: %d scan(s)", p, count)
