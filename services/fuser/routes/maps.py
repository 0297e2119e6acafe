"""``GET /maps/{name}`` (a selection as msgpack or PNG) and ``GET /maps/{name}/meta`` (its header)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, HTTPException, Query, Request, Response

from common import layers as L
from common.gridmap import MapQuery, parse_query
from common.keys import MAPS
from services.fuser.deps import FuserDep
from services.fuser.schemas import MapMeta

_NAME = "(" + "|".join(L.ALL) + ")"
LAYERS_PATTERN = f"^{_NAME}(,{_NAME})*$"
_NUM = r"-?[0-9]+(\.[0-9]+)?"
BBOX_PATTERN = f"^{_NUM},{_NUM},{_NUM},{_NUM}$"
KNOWN_PARAMS = ("layers", "bbox", "format")

MapName = Literal["elevation", "fused"]

router = APIRouter(tags=["maps"])


@router.get("/maps/{name}", response_class=Response,
            responses={200: {"content": {"application/msgpack": {}, "image/png": {}}},
                       404: {"description": "no map yet"}, 422: {"description": "bad selector"}})
def get_map(name: MapName, fuser: FuserDep, request: Request,
            layers: Annotated[str | None, Query(description="comma-separated layer names",
                                                pattern=LAYERS_PATTERN)] = None,
            bbox: Annotated[str | None, Query(description="xmin,ymin,xmax,ymax in odom metres",
                                              pattern=BBOX_PATTERN)] = None,
            format: Literal["msgpack", "png"] = "msgpack") -> Response:
    """The latest map, or a selection of its layers and cells, as a GridMap (msgpack) or one layer as PNG."""
    assert name in MAPS
    unknown = sorted(set(request.query_params) - set(KNOWN_PARAMS))
    if unknown:
        raise HTTPException(422, f"unknown query parameter(s) {unknown}; known: {', '.join(KNOWN_PARAMS)}")
    params = {k: v for k, v in (("layers", layers), ("bbox", bbox), ("format", format)) if v}
    try:
        q: MapQuery = parse_query(params)
        out = (fuser.fused if name == "fused" else fuser.elevation).render(q)
    except ValueError as e:
        raise HTTPException(422, str(e)) from None
    if out is None:
        raise HTTPException(404, f"no {name} map yet")
    return Response(out[0], media_type=out[1], headers={"Cache-Control": "no-store"})


@router.get("/maps/{name}/meta")
def map_meta(name: MapName, fuser: FuserDep) -> MapMeta:
    """The latest map's header (geometry, robot position, sequence number, layer names) without its data."""
    m = (fuser.fused if name == "fused" else fuser.elevation).get()
    if m is None:
        raise HTTPException(404, f"no {name} map yet")
    return MapMeta(stamp_ns=m.stamp_ns, frame_id=m.frame_id, resolution=m.resolution, origin=list(m.origin),
                   shape=list(m.shape), robot_xy=list(m.robot_xy), seq=m.seq, layers=sorted(m.layers))
