"""The shared record of recorded range data: one :class:`Scan` per measurement, and small helpers the
format readers share (finite rows, a pose from translation + quaternion)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from common.errors import InvalidInput
from common.geometry import check_rigid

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
