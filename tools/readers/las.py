"""ASPRS ``.las`` / ``.laz`` with laspy (``laz`` through the lazrs backend): one Scan per file.

Coordinates are converted to metres with the file's linear unit: from the WKT coordinate-system VLR
(the ``UNIT`` of the projected CRS, the vertical CRS's own unit when there is one) or else the
GeoTIFF keys (ProjLinearUnitsGeoKey 3076, VerticalUnitsGeoKey 4099); without either, metres. A
vertical unit that is not stated is taken to be the horizontal one. ``odom`` is the file's CRS in
metres: points are stored relative to the floor of their minimum corner (so they keep their
precision as float32) and ``T_odom_sensor`` is the translation to that corner
(``sensor_origin_known = False``: airborne tiles do not record the scanner's position).
``classification`` is kept per point.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import ConfigError, InvalidInput
from tools.readers.scan import Scan, finite_rows

log = logging.getLogger(__name__)

#: EPSG unit-of-measure codes -> metres.
EPSG_UNITS_M = {9001: 1.0, 9002: 0.3048, 9003: 1200.0 / 3937.0, 9005: 0.9144, 9036: 1000.0}
GEOKEY_PROJ_LINEAR_UNITS, GEOKEY_VERTICAL_UNITS = 3076, 4099


def _node_unit(wkt: str, names: tuple[str, ...]) -> float | None:
    """Factor of the last direct UNIT/LENGTHUNIT child of the first WKT node called one of ``names``."""
    m = re.search(r"\b(" + "|".join(names) + r")\[", wkt)
    if m is None:
        return None
    depth, factor, i = 0, None, m.end() - 1
    while i < len(wkt):
        c = wkt[i]
        if c in "[(":
            depth += 1
        elif c in "])":
            depth -= 1
            if depth == 0:
                break
        elif depth == 1 and (u := re.match(r'(LENGTHUNIT|UNIT)\["[^"]*",\s*([0-9.eE+-]+)', wkt[i:])):
            factor = float(u.group(2))
            i += u.end() - 1
        i += 1
    return factor


def units_m(header: Any) -> tuple[float, float]:
    """(horizontal, vertical) size of the file's coordinate unit [m]."""
    for vlr in header.vlrs:
        wkt = getattr(vlr, "string", None)
        if isinstance(wkt, str) and wkt.strip():
            h = _node_unit(wkt, ("PROJCS", "PROJCRS"))
            if h is not None:
                return h, _node_unit(wkt, ("VERT_CS", "VERTCRS")) or h
    for vlr in header.vlrs:
        keys = {k.id: k.value_offset for k in getattr(vlr, "geo_keys", [])}
        if GEOKEY_PROJ_LINEAR_UNITS in keys:
            h = EPSG_UNITS_M.get(keys[GEOKEY_PROJ_LINEAR_UNITS])
            if h is None:
                raise InvalidInput("las", f"unknown linear unit code {keys[GEOKEY_PROJ_LINEAR_UNITS]}", "units")
            return h, EPSG_UNITS_M.get(keys.get(GEOKEY_VERTICAL_UNITS, -1), h)
    log.info("no coordinate system in the file: coordinates taken as metres")
    return 1.0, 1.0


def read_las(path: Path) -> Iterator[Scan]:
    """One Scan with every point of a LAS/LAZ file (kind ``lidar``, frame = file stem)."""
    try:
        import laspy
    except ImportError as e:
        raise ConfigError(f"{path}: reading LAS/LAZ needs laspy (pip install 'tta[io]')") from e
    try:
        las = laspy.read(path)
    except laspy.errors.LaspyException as e:
        raise InvalidInput(str(path), f"laspy cannot read it ({e})", "format") from e
    try:
        uh, uv = units_m(las.header)
    except InvalidInput as e:
        raise InvalidInput(str(path), str(e), e.kind) from e
    xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1) * np.array([uh, uh, uv])
    if xyz.shape[0] == 0:
        raise InvalidInput(str(path), "the file holds no point", "empty")
    corner = np.floor(xyz.min(axis=0))
    pts = (xyz - corner).astype(np.float32)
    keep = finite_rows(pts)
    T = np.eye(4)
    T[:3, 3] = corner
    yield Scan(pts[keep], T, sensor=path.stem, frame_id=path.stem,
               intensity=np.asarray(las.intensity, np.float32)[keep],
               classification=np.asarray(las.classification, np.uint8)[keep], sensor_origin_known=False)
