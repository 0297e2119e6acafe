"""Recorded range data -> :class:`Scan` objects, one reader per file format.

``read_scans(path)`` picks the reader from the file name: ``.npy``/``.npz`` (here), ``.pcd``, ``.ply``,
``.las``/``.laz``, VLP-16 ``.pcap`` and ROS bags ``.bag``/``.db3``/``.mcap`` (one module per format in this package).
Every reader drops non-finite points (PCD and PointCloud2 use NaN for "no return"), gives
``stamp_ns = 0`` where the file carries no time and an identity ``T_odom_sensor`` where it carries no
pose, and raises :class:`InvalidInput` naming the path for a file it cannot use (:class:`ConfigError`
for an unknown extension or a missing optional package).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from pathlib import Path

from common.errors import ConfigError, InvalidInput, TerrainError
from tools.readers import las, npy, pcap, pcd, ply, rosbag
from tools.readers.scan import Scan, ScanKind, finite_rows, pose_from

__all__ = ["Scan", "ScanKind", "finite_rows", "pose_from", "read_scans"]

log = logging.getLogger(__name__)


def _readers() -> dict[str, Callable[[Path], Iterator[Scan]]]:
    return {".npy": npy.read_npy, ".npz": npy.read_npz, ".pcd": pcd.read_pcd, ".ply": ply.read_ply,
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
