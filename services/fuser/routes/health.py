"""``GET /health``: the fleet view, from every service's latest Zenoh health."""

from __future__ import annotations

from collections.abc import Iterable

from fastapi import APIRouter, Response

from common.messages import Status
from services.fuser.deps import FuserDep
from services.fuser.schemas import FleetHealth

router = APIRouter(tags=["health"])


def worst(statuses: Iterable[Status]) -> Status:
    """The worst of some statuses (``down`` > ``degraded`` > ``ok``); ``ok`` for none."""
    seen = set(statuses)
    if "down" in seen:
        return "down"
    return "degraded" if "degraded" in seen else "ok"


@router.get("/health", response_model=FleetHealth, responses={503: {"description": "a service is down"}},
            summary="Health of segmenter, mapper and fuser, from their Zenoh health")
def fleet_health(fuser: FuserDep, response: Response) -> FleetHealth:
    """The fleet's worst status and each service's latest health; a service silent for too long is down.
    The status code is 503 while any service is down."""
    services = fuser.fleet()
    out = FleetHealth(status=worst(s.status for s in services.values()), services=services)
    if out.status == "down":
        response.status_code = 503
    return out
