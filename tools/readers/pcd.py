"""PCL ``.pcd`` files (v0.5-0.7): ``DATA ascii``, ``binary`` and ``binary_compressed`` (LZF).

The x, y, z fields are found by name (any type, any position among the other fields); ``intensity``
is kept when present. ``VIEWPOINT tx ty tz qw qx qy qz`` is the sensor pose (``T_odom_sensor``).
Binary data is little-endian: record-interleaved for ``binary``, one field after the other for
``binary_compressed`` (PCL's layout), after a header of two uint32 (compressed, uncompressed size).
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from common.errors import InvalidInput
from tools.readers.scan import Scan, finite_rows, pose_from

TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
         ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}


@dataclass(frozen=True)
class PcdHeader:
    fields: list[str]
    dtypes: list[str]
    counts: list[int]
    points: int
    viewpoint: tuple[float, ...]
    data: str
    offset: int
    """Byte offset of the data section."""


def _header(raw: bytes, path: Path) -> PcdHeader:
    entries: dict[str, list[str]] = {}
    pos = 0
    while "DATA" not in entries:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise InvalidInput(str(path), "no DATA line: not a PCD file or a truncated header", "format")
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if line and not line.startswith("#"):
            key, *values = line.split()
            entries[key.upper()] = values
    try:
        fields = entries["FIELDS"]
        sizes = [int(v) for v in entries["SIZE"]]
        counts = [int(v) for v in entries.get("COUNT", ["1"] * len(fields))]
        dtypes = [TYPES[(t.upper(), s)] for t, s in zip(entries["TYPE"], sizes, strict=True)]
        n = int(entries["POINTS"][0]) if "POINTS" in entries else int(entries["WIDTH"][0]) * int(entries["HEIGHT"][0])
        viewpoint = tuple(float(v) for v in entries.get("VIEWPOINT", ["0", "0", "0", "1", "0", "0", "0"]))
    except (KeyError, ValueError, IndexError) as e:
        raise InvalidInput(str(path), f"bad or missing header entry ({type(e).__name__}: {e})", "format") from e
    if not len(fields) == len(sizes) == len(counts) or len(viewpoint) != 7:
        raise InvalidInput(str(path), "FIELDS, SIZE, TYPE and COUNT differ in length, or VIEWPOINT is not 7 values",
                           "format")
    missing = {"x", "y", "z"} - set(fields)
    if missing:
        raise InvalidInput(str(path), f"no field(s) {sorted(missing)} among {fields}", "format")
    return PcdHeader(fields, dtypes, counts, n, viewpoint, entries["DATA"][0].lower(), pos)


def _record_dtype(h: PcdHeader) -> np.dtype[np.void]:
    names = [f if f != "_" else f"_pad{i}" for i, f in enumerate(h.fields)]  # PCL pads with fields named "_"
    return np.dtype([(n, d, (c,)) if c > 1 else (n, d) for n, d, c in zip(names, h.dtypes, h.counts, strict=True)])


def lzf_decompress(data: bytes, expected_size: int) -> bytes:
    """Decompress a raw LZF stream (liblzf's format, as PCL writes it).

    A control byte below 32 starts a literal run of ``ctrl + 1`` bytes; otherwise it is a back
    reference of length ``(ctrl >> 5) + 2`` (7 means: add the next byte) at distance
    ``((ctrl & 31) << 8) + next byte + 1``.

    :raises InvalidInput: on a corrupt stream or an output size other than ``expected_size``.
    """
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        ctrl = data[i]
        i += 1
        if ctrl < 32:
            out += data[i:i + ctrl + 1]
            i += ctrl + 1
            continue
        length = ctrl >> 5
        if length == 7:
            length += data[i]
            i += 1
        start = len(out) - ((ctrl & 0x1F) << 8) - data[i] - 1
        i += 1
        length += 2
        if start < 0 or i > n:
            raise InvalidInput("lzf", f"back reference before the start of the output at input byte {i}", "format")
        period = len(out) - start
        chunk = out[start:start + min(length, period)]
        out += (chunk * (length // len(chunk) + 1))[:length]
    if len(out) != expected_size:
        raise InvalidInput("lzf", f"decompressed {len(out)} bytes, the header says {expected_size}", "format")
    return bytes(out)


def _records(raw: bytes, h: PcdHeader, path: Path) -> NDArray[np.void]:
    dt = _record_dtype(h)
    body = raw[h.offset:]
    if h.points == 0:
        return np.zeros(0, dt)
    if h.data == "ascii":
        table = np.loadtxt(io.StringIO(body.decode("ascii", "replace")), dtype=np.float64, ndmin=2)
        if table.shape != (h.points, sum(h.counts)):
            raise InvalidInput(str(path), f"ascii data is {table.shape}, expected ({h.points}, {sum(h.counts)})",
                               "shape")
        rec = np.zeros(h.points, dt)
        col = 0
        for name, c in zip(dt.names or (), h.counts, strict=True):
            rec[name] = table[:, col] if c == 1 else table[:, col:col + c]
            col += c
        return rec
    if h.data == "binary":
        if len(body) < h.points * dt.itemsize:
            raise InvalidInput(str(path), f"binary data is {len(body)} bytes, expected {h.points * dt.itemsize}",
                               "shape")
        return np.frombuffer(body, dt, count=h.points)
    if h.data == "binary_compressed":
        return _compressed_records(body, h, dt, path)
    raise InvalidInput(str(path), f"DATA {h.data!r} is not ascii, binary or binary_compressed", "format")


def _compressed_records(body: bytes, h: PcdHeader, dt: np.dtype[np.void], path: Path) -> NDArray[np.void]:
    if len(body) < 8:
        raise InvalidInput(str(path), "binary_compressed data has no size header", "format")
    compressed, size = (int(v) for v in np.frombuffer(body[:8], "<u4"))
    if size != h.points * dt.itemsize:
        raise InvalidInput(str(path), f"uncompressed size {size}, expected {h.points * dt.itemsize}", "shape")
    try:
        plain = lzf_decompress(body[8:8 + compressed], size)
    except InvalidInput as e:
        raise InvalidInput(str(path), str(e), e.kind) from e
    rec = np.zeros(h.points, dt)
    pos = 0
    for name in dt.names or ():  # PCL stores each field for all points, one field after the other
        field = dt.fields[name][0] if dt.fields else dt
        nbytes = field.itemsize * h.points
        rec[name] = np.frombuffer(plain, field.base, count=h.points * max(1, field.itemsize // field.base.itemsize),
                                  offset=pos).reshape(rec[name].shape)
        pos += nbytes
    return rec


def read_pcd(path: Path) -> Iterator[Scan]:
    """One Scan from a PCD file (frame = file stem; pose from VIEWPOINT)."""
    raw = path.read_bytes()
    h = _header(raw, path)
    rec = _records(raw, h, path)
    pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float32)
    keep = finite_rows(pts)
    intensity = rec["intensity"][keep].astype(np.float32) if "intensity" in h.fields else None
    T = pose_from(np.asarray(h.viewpoint[:3]), np.asarray(h.viewpoint[3:]))
    yield Scan(pts[keep], T, sensor=path.stem, frame_id=path.stem, intensity=intensity)
