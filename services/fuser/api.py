"""The fuser's REST surface (DESIGN.md section 7): fleet health, tunables, maps, metrics, dashboard."""

from __future__ import annotations

import ipaddress
import secrets
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response
from fastapi.responses import FileResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from common import layers as L
from common.gridmap import MapQuery, parse_query
from common.keys import MAPS
from common.settings import Tunables
from services.fuser.service import Fuser

STATIC = Path(__file__).parent / "static"
_NAME = "(" + "|".join(L.ALL) + ")"
LAYERS_PATTERN = f"^{_NAME}(,{_NAME})*$"
_NUM = r"-?[0-9]+(\.[0-9]+)?"
BBOX_PATTERN = f"^{_NUM},{_NUM},{_NUM},{_NUM}$"
bearer = HTTPBearer(auto_error=False)


def get_fuser(request: Request) -> Fuser:
    fuser: Fuser | None = getattr(request.app.state, "service", None)
    if fuser is None:
        raise HTTPException(503, "fuser is starting")
    return fuser


FuserDep = Annotated[Fuser, Depends(get_fuser)]


def require_token(request: Request,
                  cred: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> None:
    """Writes need ``Authorization: Bearer <token>``: 401 without one, 403 with a wrong one."""
    expected: str | None = request.app.state.write_token
    if cred is None:
        raise HTTPException(401, "missing bearer token", headers={"WWW-Authenticate": "Bearer"})
    if expected is None:
        raise HTTPException(403, "writes are disabled: no API token is configured (TTA_API_TOKEN)")
    if not secrets.compare_digest(cred.credentials.encode(), expected.encode()):
        raise HTTPException(403, "invalid token")


def require_read(request: Request) -> None:
    """Reads follow ``read_access``: open, open on loopback (others need the token), or token only.

    Reads are open by default, so the OpenAPI schema declares no security for them; the header is
    read here directly.
    """
    mode = request.app.state.read_access
    if mode == "open" or (mode == "loopback" and _is_loopback(request.client.host if request.client else "")):
        return
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    cred = HTTPAuthorizationCredentials(scheme=scheme, credentials=token) if scheme.lower() == "bearer" else None
    require_token(request, cred)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host in ("localhost", "testclient")  # starlette's TestClient calls itself "testclient"


def partial_model(model: type[BaseModel], name: str) -> type[BaseModel]:
    """All-optional twin of a settings model: any field may be left out, none may be null (types and
    known keys are checked here; values are checked on the merged tree)."""
    fields: dict[str, Any] = {}
    for field_name, f in model.model_fields.items():
        ann = f.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            ann = partial_model(ann, name + field_name.title().replace("_", ""))
        typed = Annotated[ann, *f.metadata] if f.metadata else ann  # keep ge/le/gt bounds in the schema
        fields[field_name] = (typed, Field(default=None, description=f.description,
                                           json_schema_extra=lambda s: s.pop("default", None)))
    return create_model(name, __config__=ConfigDict(extra="forbid"), **fields)


TunablesPatch = partial_model(Tunables, "TunablesPatch")


class ConfigResponse(BaseModel):
    version: int
    body: Tunables


class FleetHealth(BaseModel):
    status: Literal["ok", "degraded", "down"]
    services: dict[str, dict[str, Any]]


def worst(statuses: list[str]) -> Literal["ok", "degraded", "down"]:
    if "down" in statuses:
        return "down"
    return "degraded" if "degraded" in statuses else "ok"


def build_router() -> APIRouter:
    router = APIRouter(dependencies=[Depends(require_read)])

    @router.get("/health", response_model=FleetHealth, tags=["health"],
                summary="Health of segmenter, mapper and fuser, from their Zenoh health")
    def fleet_health(fuser: FuserDep) -> FleetHealth:
        services = fuser.fleet()
        return FleetHealth(status=worst([s["status"] for s in services.values()]), services=services)

    @router.get("/config", response_model=ConfigResponse, tags=["config"])
    def get_config(fuser: FuserDep) -> ConfigResponse:
        t, v = fuser.store.current()
        return ConfigResponse(version=v, body=t)

    @router.patch("/config", response_model=ConfigResponse, tags=["config"],
                  dependencies=[Depends(require_token)],
                  responses={400: {"description": "body is not JSON"}, 401: {"description": "no token"},
                             403: {"description": "wrong token, or writes disabled"}})
    def patch_config(update: TunablesPatch, fuser: FuserDep) -> ConfigResponse:  # type: ignore[valid-type]
        try:
            t, v = fuser.patch_config(update.model_dump(exclude_unset=True))  # type: ignore[attr-defined]
        except ValidationError as e:
            raise HTTPException(422, [{"loc": ["body", *err["loc"]], "msg": err["msg"], "type": err["type"]}
                                      for err in e.errors(include_url=False, include_input=False)]) from None
        return ConfigResponse(version=v, body=t)

    @router.get("/maps/{name}", tags=["maps"], response_class=Response,
                responses={200: {"content": {"application/msgpack": {}, "image/png": {}}},
                           404: {"description": "no map yet"}, 422: {"description": "bad selector"}})
    def get_map(name: Literal["elevation", "fused"], fuser: FuserDep, request: Request,
                layers: Annotated[str | None, Query(description="comma-separated layer names",
                                                    pattern=LAYERS_PATTERN)] = None,
                bbox: Annotated[str | None, Query(description="xmin,ymin,xmax,ymax in odom metres",
                                                  pattern=BBOX_PATTERN)] = None,
                format: Literal["msgpack", "png"] = "msgpack") -> Response:
        assert name in MAPS
        unknown = sorted(set(request.query_params) - {"layers", "bbox", "format"})
        if unknown:
            raise HTTPException(422, f"unknown query parameter(s) {unknown}; known: layers, bbox, format")
        params = {k: v for k, v in (("layers", layers), ("bbox", bbox), ("format", format)) if v}
        try:
            q: MapQuery = parse_query(params)
            out = (fuser.fused if name == "fused" else fuser.elevation).render(q)
        except ValueError as e:
            raise HTTPException(422, str(e)) from None
        if out is None:
            raise HTTPException(404, f"no {name} map yet")
        return Response(out[0], media_type=out[1], headers={"Cache-Control": "no-store"})

    @router.get("/maps/{name}/meta", tags=["maps"])
    def map_meta(name: Literal["elevation", "fused"], fuser: FuserDep) -> dict[str, Any]:
        m = (fuser.fused if name == "fused" else fuser.elevation).get()
        if m is None:
            raise HTTPException(404, f"no {name} map yet")
        return {"stamp_ns": m.stamp_ns, "frame_id": m.frame_id, "resolution": m.resolution,
                "origin": list(m.origin), "shape": list(m.shape), "robot_xy": list(m.robot_xy),
                "seq": m.seq, "layers": sorted(m.layers)}

    @router.get("/metrics", tags=["metrics"], response_class=Response)
    def metrics(fuser: FuserDep) -> Response:
        lines = ["# TYPE tta_up gauge", "# TYPE tta_events_total counter", "# TYPE tta_config_version gauge"]
        for name, h in fuser.fleet().items():
            lines.append(f'tta_up{{service="{name}"}} {0 if h["status"] == "down" else 1}')
            for c, n in sorted((h.get("counters") or {}).items()):
                lines.append(f'tta_events_total{{service="{name}",event="{c}"}} {int(n)}')
        lines.append(f"tta_config_version {fuser.store.current()[1]}")
        return Response("\n".join(lines) + "\n", media_type="text/plain; version=0.0.4")

    @router.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @router.get("/dashboard.js", include_in_schema=False)
    def dashboard_js() -> FileResponse:
        return FileResponse(STATIC / "dashboard.js", media_type="text/javascript")

    return router
