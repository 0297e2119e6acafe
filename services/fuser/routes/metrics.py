"""``GET /metrics``: the fleet's liveness and event counters in the Prometheus text format."""

from __future__ import annotations

from collections.abc import Mapping

from fastapi import APIRouter, Response

from services.fuser.deps import FuserDep
from services.fuser.schemas import ServiceHealth

#: Prometheus text exposition format, version 0.0.4.
MEDIA_TYPE = "text/plain; version=0.0.4"

router = APIRouter(tags=["metrics"])


def label(value: str) -> str:
    """A Prometheus label value, escaped (backslash, double quote, newline) so no name can end the label
    or start a line of its own."""
    return value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def prometheus_text(fleet: Mapping[str, ServiceHealth], config_version: int) -> str:
    """``tta_up`` and ``tta_events_total`` per service (counters sorted by name), then ``tta_config_version``."""
    lines = ["# TYPE tta_up gauge", "# TYPE tta_events_total counter", "# TYPE tta_config_version gauge"]
    for name, h in fleet.items():
        lines.append(f'tta_up{{service="{label(name)}"}} {0 if h.status == "down" else 1}')
        for c, n in sorted(h.counters.items()):
            lines.append(f'tta_events_total{{service="{label(name)}",event="{label(c)}"}} {int(n)}')
    lines.append(f"tta_config_version {config_version}")
    return "\n".join(lines) + "\n"


@router.get("/metrics", response_class=Response)
def metrics(fuser: FuserDep) -> Response:
    """Liveness and event counters of every service, and the tunables version, for Prometheus."""
    return Response(prometheus_text(fuser.fleet(), fuser.store.current()[1]), media_type=MEDIA_TYPE)
