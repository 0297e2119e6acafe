"""Stanford ``.ply`` point clouds: the ``vertex`` element's x, y, z (and intensity), ascii or binary.

Formats ``ascii 1.0``, ``binary_little_endian 1.0`` and ``binary_big_endian 1.0``. Other vertex
properties are skipped by type; elements after ``vertex`` (faces, ...) are ignored. An element before
``vertex`` is skipped when its size is fixed (no list property in binary files).
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from common.errors import InvalidInput
from tools.readers.scan import Scan, finite_rows

TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
         "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
         "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}

Element = tuple[str, int, list[tuple[str, str | None]]]
"""(name, count, [(property name, numpy type or None for a list property)])."""


def _header(raw: bytes, path: Path) -> tuple[str, list[Element], int]:
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InvalidInput(str(path), "not a PLY file (no 'ply' magic or no 'end_header')", "format")
    body = raw.find(b"\n", end) + 1
    fmt = None
    elements: list[Element] = []
    for line in raw[:end].decode("ascii", "replace").splitlines()[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements and len(words) >= 3:
            if words[1] == "list":
                elements[-1][2].append((words[-1], None))
            elif words[1] in TYPES:
                elements[-1][2].append((words[2], TYPES[words[1]]))
            else:
                raise InvalidInput(str(path), f"unknown property type {words[1]!r}", "format")
    if fmt not in FORMATS:
        raise InvalidInput(str(path), f"format {fmt!r} is not one of {sorted(FORMATS)}", "format")
    return fmt, elements, body


def _vertex_dtype(props: list[tuple[str, str | None]], order: str, path: Path) -> np.dtype[np.void]:
    if any(t is None for _, t in props):
        raise InvalidInput(str(path), "a list property in the vertex element is not supported", "format")
    return np.dtype([(name, order + str(t)) for name, t in props])


def read_ply(path: Path) -> Iterator[Scan]:
    """One Scan from the vertex element of a PLY file (frame = file stem, identity pose)."""
    raw = path.read_bytes()
    fmt, elements, body = _header(raw, path)
    order = FORMATS[fmt]
    skip_rows = skip_bytes = 0
    for name, count, props in elements:
        if name == "vertex":
            break
        if fmt != "ascii" and any(t is None for _, t in props):
            raise InvalidInput(str(path), f"element {name!r} with a list property precedes 'vertex'", "format")
        skip_rows += count
        skip_bytes += count * (0 if fmt == "ascii" else _vertex_dtype(props, order, path).itemsize)
    else:
        raise InvalidInput(str(path), "no 'vertex' element", "format")
    dt = _vertex_dtype(props, order or "<", path)
    if missing := {"x", "y", "z"} - set(dt.names or ()):
        raise InvalidInput(str(path), f"vertex has no {sorted(missing)} property", "format")
    if fmt == "ascii":
        lines = raw[body:].decode("ascii", "replace").splitlines()[skip_rows:skip_rows + count]
        if len(lines) < count:
            raise InvalidInput(str(path), f"{len(lines)} vertex lines, the header says {count}", "shape")
        table = np.loadtxt(io.StringIO("\n".join(lines)), dtype=np.float64, ndmin=2) if count else np.zeros((0, 3))
        cols = {n: table[:, i] for i, n in enumerate(dt.names or ())}
    else:
        start = body + skip_bytes
        if len(raw) - start < count * dt.itemsize:
            raise InvalidInput(str(path), f"{len(raw) - start} vertex bytes, expected {count * dt.itemsize}", "shape")
        rec = np.frombuffer(raw, dt, count=count, offset=start)
        cols = {n: rec[n] for n in dt.names or ()}
    pts = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float32)
    keep = finite_rows(pts)
    intensity = cols["intensity"][keep].astype(np.float32) if "intensity" in cols else None
    yield Scan(pts[keep], np.eye(4), sensor=path.stem, frame_id=path.stem, intensity=intensity)
