"""Request and response models of the fuser's REST API (DESIGN.md section 7)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, create_model

from common.messages import Status
from common.settings import Tunables
from services.runtime import InfoValue, Ready, SensorState

__all__ = ["ConfigResponse", "FleetHealth", "MapMeta", "Ready", "SensorState", "ServiceHealth", "TunablesPatch",
           "partial_model"]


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


if TYPE_CHECKING:
    # A model built at run time is not a type to mypy; this stand-in gives handlers BaseModel's API.
    class TunablesPatch(BaseModel):
        """A partial update of the tunables."""
else:
    TunablesPatch = partial_model(Tunables, "TunablesPatch")


class ConfigResponse(BaseModel):
    """The current tunables with their version."""

    version: int
    body: Tunables


class ServiceHealth(BaseModel):
    """One service's entry in the fleet view: its latest health and how old it is."""

    service: str
    status: Status
    sensors: dict[str, SensorState] = {}
    counters: dict[str, int] = {}
    config_version: int = Field(0, description="tunables version the service runs; 0 if unknown")
    detail: str = ""
    info: dict[str, InfoValue] | None = None
    age_s: float | None = Field(None, description="time since its health arrived [s]; null if never heard from")


class FleetHealth(BaseModel):
    """The worst status of the fleet and each service's health."""

    status: Status
    services: dict[str, ServiceHealth]


T = TypeVar("T")
# a list, not a tuple: a tuple's schema (prefixItems) trips schema tools such as schemathesis
Pair = Annotated[list[T], Field(min_length=2, max_length=2)]


class MapMeta(BaseModel):
    """A map's header without its layers' data."""

    stamp_ns: int
    frame_id: str
    resolution: float = Field(description="cell size [m]")
    origin: Pair[float] = Field(description="x, y of the centre of cell [0, 0] in frame_id [m]")
    shape: Pair[int] = Field(description="nx, ny")
    robot_xy: Pair[float] = Field(description="x, y of the robot in frame_id [m]")
    seq: int
    layers: list[str] = Field(description="layer names, sorted")
