"""Grid-map queries shared by every map server: selector parsing, layer subsets, bbox crops, PNG.

Selector parameters (DESIGN.md section 4): ``layers=a,b``, ``bbox=xmin,ymin,xmax,ymax`` (odom metres),
``format=msgpack|png`` (png: one layer, colour-mapped).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from common.geometry import GridGeometry
from common.messages import GridMap

#: Fixed colour ranges for PNG rendering of well-known layers; others use their own finite min/max.
PNG_RANGES: dict[str, tuple[float, float]] = {
    "t_slope": (0.0, 1.0), "t_step": (0.0, 1.0), "t_roughness": (0.0, 1.0), "t_geometric": (0.0, 1.0),
    "t_appearance": (0.0, 1.0), "t_fused": (0.0, 1.0), "class_confidence": (0.0, 1.0),
    "slope_deg": (0.0, 45.0), "step_m": (0.0, 0.3), "roughness_m": (0.0, 0.1),
}


@dataclass(frozen=True)
class MapQuery:
    """A parsed map selector."""

    layers: tuple[str, ...] | None = None
    bbox: tuple[float, float, float, float] | None = None
    format: Literal["msgpack", "png"] = "msgpack"


def parse_query(params: dict[str, str]) -> MapQuery:
    """Parse selector parameters; raises ValueError with a readable message on bad values."""
    unknown = set(params) - {"layers", "bbox", "format"}
    if unknown:
        raise ValueError(f"unknown selector parameter(s) {sorted(unknown)}; known: layers, bbox, format")
    layers = None
    if params.get("layers"):
        layers = tuple(x.strip() for x in params["layers"].split(",") if x.strip())
    bbox = None
    if params.get("bbox"):
        try:
            vals = tuple(float(v) for v in params["bbox"].split(","))
        except ValueError:
            raise ValueError(f"bbox must be xmin,ymin,xmax,ymax in metres, got {params['bbox']!r}") from None
        if len(vals) != 4 or not all(math.isfinite(v) for v in vals) or vals[0] > vals[2] or vals[1] > vals[3]:
            raise ValueError(f"bbox must be xmin,ymin,xmax,ymax with min <= max, got {params['bbox']!r}")
        bbox = (vals[0], vals[1], vals[2], vals[3])
    fmt = params.get("format", "msgpack") or "msgpack"
    if fmt not in ("msgpack", "png"):
        raise ValueError(f"format must be msgpack or png, got {fmt!r}")
    if fmt == "png" and layers is not None and len(layers) != 1:
        raise ValueError("format=png takes exactly one layer")
    return MapQuery(layers, bbox, fmt)  # type: ignore[arg-type]


def geometry_of(m: GridMap) -> GridGeometry:
    """The GridGeometry a GridMap message describes."""
    return GridGeometry(m.resolution, m.shape, m.origin, m.frame_id)


def select(m: GridMap, q: MapQuery) -> GridMap:
    """The map restricted to ``q.layers`` (in that order) and cropped to ``q.bbox``.

    The crop keeps the cells whose centres lie inside the bbox. Raises ValueError for a layer the map
    does not have, or a bbox that contains no cell centre of the map.
    """
    layers = m.layers
    if q.layers is not None:
        missing = [n for n in q.layers if n not in m.layers]
        if missing:
            raise ValueError(f"unknown layer(s) {missing}; this map has {sorted(m.layers)}")
        layers = {n: m.layers[n] for n in q.layers}
    origin, shape = m.origin, m.shape
    if q.bbox is not None:
        g = geometry_of(m)
        eps = 1e-9  # a bbox edge through a cell centre includes that cell
        ix0 = max(math.ceil((q.bbox[0] - g.origin_xy_m[0]) / g.resolution_m - eps), 0)
        iy0 = max(math.ceil((q.bbox[1] - g.origin_xy_m[1]) / g.resolution_m - eps), 0)
        ix1 = min(math.floor((q.bbox[2] - g.origin_xy_m[0]) / g.resolution_m + eps), m.shape[0] - 1)
        iy1 = min(math.floor((q.bbox[3] - g.origin_xy_m[1]) / g.resolution_m + eps), m.shape[1] - 1)
        if ix0 > ix1 or iy0 > iy1:
            raise ValueError(f"bbox {q.bbox} does not overlap the map")
        layers = {n: np.ascontiguousarray(a[ix0:ix1 + 1, iy0:iy1 + 1]) for n, a in layers.items()}
        origin = g.center_of(ix0, iy0)
        shape = (ix1 - ix0 + 1, iy1 - iy0 + 1)
    return dataclasses.replace(m, layers=layers, origin=origin, shape=shape)


def render_png(layer: NDArray[Any], name: str = "") -> bytes:
    """One layer as a colour-mapped PNG, viewed from above: +x up, +y left, unknown transparent."""
    a = np.asarray(layer, np.float32)
    lo, hi = PNG_RANGES.get(name, (math.nan, math.nan))
    known = np.isfinite(a)
    if not math.isfinite(lo):
        lo, hi = (float(a[known].min()), float(a[known].max())) if known.any() else (0.0, 1.0)
    scaled = np.clip((a - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    if name.startswith("t_"):  # scores: red (0) to green (1)
        idx = (np.nan_to_num(scaled) * 255).astype(np.uint8)
        bgr = np.stack([np.zeros_like(idx), idx, 255 - idx], axis=-1)
    else:
        bgr = cv2.applyColorMap((np.nan_to_num(scaled) * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    bgra = np.dstack([bgr, np.where(known, 255, 0).astype(np.uint8)])
    top_view = np.ascontiguousarray(bgra[::-1, ::-1])  # rows = -x ... so +x is up; columns: +y to the left
    ok, buf = cv2.imencode(".png", top_view)
    if not ok:
        raise ValueError(f"PNG encoding of layer {name!r} failed")
    return buf.tobytes()
