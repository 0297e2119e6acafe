"""``.npy`` and ``.npz`` point arrays."""

from __future__ import annotations

import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from common.errors import InvalidInput
from tools.readers.scan import Scan, finite_rows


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
