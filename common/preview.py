"""Maps for narrow links: a GridMap quantised per layer and compressed (MapPreview), and back.

Quantisation by layer (the one table, :func:`quantisation`):

- ``unit8``: scores in [0, 1] (``t_*``, ``class_confidence``) as ``round(254 v)``, 255 = NaN;
  error <= 1/508.
- ``u8``: ``class_id`` and ``sources`` unchanged (already uint8).
- ``u16``: ``n_points`` clipped to 65535.
- ``f16``: everything else (heights, variances, slopes, ages) as IEEE half floats, NaN kept;
  relative error <= 2^-11, so an elevation of 2 m is kept to 1 mm.

Each layer's bytes (C order, (nx, ny)) are zlib-compressed; the map's grid travels unchanged.
Expanding refuses a layer whose data does not decompress to exactly its size (and never inflates
more than that: a compression bomb stops at the expected size).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common import layers as L
from common.errors import DecodeError
from common.messages import GridMap, MapPreview

_DTYPE: dict[str, np.dtype[Any]] = {"unit8": np.dtype("u1"), "u8": np.dtype("u1"), "u16": np.dtype("<u2"),
                                    "f16": np.dtype("<f2")}
_UNIT = frozenset({L.T_SLOPE, L.T_STEP, L.T_ROUGHNESS, L.T_GEOMETRIC, L.T_GEOMETRIC_LOWER, L.T_APPEARANCE,
                   L.T_FUSED, L.CLASS_CONFIDENCE})
NAN_U8 = 255
#: The layers a remote consumer gets by default: the fused score, the height and the class.
DEFAULT_LAYERS: tuple[str, ...] = (L.T_FUSED, L.ELEVATION, L.CLASS_ID)


def quantisation(name: str, dtype: np.dtype[Any]) -> str:
    """How layer ``name`` of ``dtype`` is carried."""
    if name in _UNIT:
        return "unit8"
    if dtype == np.uint8:
        return "u8"
    if name == L.N_POINTS:
        return "u16"
    return "f16"


def _pack(q: str, a: NDArray[Any]) -> NDArray[Any]:
    if q == "unit8":
        v = np.asarray(a, np.float32)
        out = np.full(v.shape, NAN_U8, np.uint8)
        ok = np.isfinite(v)
        out[ok] = np.rint(np.clip(v[ok], 0.0, 1.0) * 254.0).astype(np.uint8)
        return out
    if q == "u8":
        return np.asarray(a, np.uint8)
    if q == "u16":
        v = np.asarray(a, np.float64)
        return np.clip(np.nan_to_num(v, nan=0.0), 0, 65535).astype("<u2")
    return np.asarray(a, "<f2")


def _unpack(q: str, a: NDArray[Any]) -> NDArray[Any]:
    if q == "unit8":
        out = a.astype(np.float32) / np.float32(254.0)
        out[a == NAN_U8] = np.nan
        return out
    if q == "u8":
        return a.copy()
    return a.astype(np.float32)  # u16, f16


def make_preview(m: GridMap, map_name: str, layers: Sequence[str] | None = DEFAULT_LAYERS,
                 level: int = 6) -> MapPreview:
    """``m`` with the chosen layers (None: all; names it lacks are skipped) quantised and compressed."""
    names = sorted(m.layers) if layers is None else [n for n in layers if n in m.layers]
    packed: dict[str, dict[str, Any]] = {}
    for n in names:
        q = quantisation(n, m.layers[n].dtype)
        packed[n] = {"q": q, "data": zlib.compress(np.ascontiguousarray(_pack(q, m.layers[n])).tobytes(), level)}
    return MapPreview(stamp_ns=m.stamp_ns, frame_id=m.frame_id, map=map_name, resolution=m.resolution,
                      origin=m.origin, shape=m.shape, robot_xy=m.robot_xy, seq=m.seq, codec="zlib", layers=packed)


def expand(p: MapPreview) -> GridMap:
    """The GridMap a preview stands for: scores and heights as float32 (NaN unknown), ids as uint8.

    :raises DecodeError: kind ``compression`` for data that does not inflate, ``shape`` for data of
        the wrong size.
    """
    nx, ny = p.shape
    out: dict[str, NDArray[Any]] = {}
    for n, layer in p.layers.items():
        q = layer["q"]
        dt = _DTYPE[q]
        size = nx * ny * dt.itemsize
        d = zlib.decompressobj()
        try:
            raw = d.decompress(layer["data"], size)
        except zlib.error as e:
            raise DecodeError(f"layers.{n}.data", "zlib data", str(e), "compression") from None
        if len(raw) != size or d.unconsumed_tail or not d.eof:
            raise DecodeError(f"layers.{n}.data", f"{size} bytes when inflated",
                              "more" if d.unconsumed_tail else f"{len(raw)}", "shape")
        out[n] = _unpack(q, np.frombuffer(raw, dt).reshape(nx, ny))
    return GridMap(stamp_ns=p.stamp_ns, frame_id=p.frame_id, resolution=p.resolution, origin=p.origin,
                   shape=p.shape, robot_xy=p.robot_xy, seq=p.seq, layers=out)
