"""Foxglove bridge settings (env ``TTA_*``, nested with ``__``, e.g. ``TTA_FOXGLOVE__PORT=8765``,
``TTA_FOXGLOVE__MAX_POINTS=10000``, ``TTA_FOXGLOVE__LAYERS='["t_fused", "elevation"]'``,
``TTA_FOXGLOVE__REST_TOKEN=...``).

Static for the life of the process. Without ``rest_token`` the fuser's tunables are shown as read-only
Foxglove parameters; with it a set is forwarded to the fuser as ``PATCH /config``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator

from common import layers as L
from common.foxglove.view import DISPLAY_LAYERS
from common.settings import HttpSettings, ServiceSettings


class FoxgloveParams(BaseModel):
    """Where the WebSocket server listens, how much of each stream it sends, and where the fuser's REST API is."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    link: Literal["vehicle", "remote"] = Field("vehicle", description="vehicle: every stream at full size (the "
                                               "bridge runs on the robot's network); remote: only the fused "
                                               "map's bounded preview (map/fused/preview), odometry and health, "
                                               "for a bridge on the far side of a radio link")
    host: str = Field("127.0.0.1", description="WebSocket server address (0.0.0.0: every interface)")
    port: int = Field(8765, ge=0, le=65535, description="WebSocket server port (0: any free port)")
    name: str = Field("tta", min_length=1, description="server name shown by Foxglove")
    max_points: int = Field(20_000, ge=1, le=10_000_000, description="LiDAR clouds are decimated (regular "
                            "stride) to at most this many points")
    camera_hz: float = Field(5.0, gt=0.0, le=100.0, description="most JPEG frames per second per camera, and "
                             "most class images per second per camera, on average (bursts of 2) [Hz]")
    jpeg_quality: int = Field(80, ge=1, le=100, description="JPEG quality of camera images")
    map_hz: float = Field(10.0, gt=0.0, le=100.0, description="most grids per second per map, on average "
                          "(bursts of 2) [Hz]; a map beyond that waits for its slot, a newer one replacing it")
    layers: tuple[str, ...] | None = Field(DISPLAY_LAYERS, description="map layers sent, those the map has (null: "
                                           "every layer; all 17 of a fused map are 4x the bytes and latency)")
    tf_resend_s: float = Field(1.0, gt=0.0, le=3600.0, description="sensor extrinsics and unchanged health "
                               "lines are sent again this often, for clients that join later [s]")
    message_backlog: int = Field(256, ge=1, le=65536, description="messages queued per client; the oldest "
                                 "is dropped beyond it (a slow client never slows the bridge)")
    fuser_url: str = Field("http://127.0.0.1:8080", pattern=r"^https?://",
                           description="the fuser's REST API: PATCH /config for parameter sets")
    rest_token: SecretStr | None = Field(None, description="the fuser's REST write token; none: parameters are "
                                         "read-only (env TTA_FOXGLOVE__REST_TOKEN)")
    rest_timeout_s: float = Field(5.0, gt=0.0, le=60.0, description="timeout of a PATCH /config [s]")

    @field_validator("layers")
    @classmethod
    def _known_layers(cls, v: tuple[str, ...] | None) -> tuple[str, ...] | None:
        if v is None:
            return None
        unknown = [n for n in v if n not in L.ALL]
        if unknown or not v:
            raise ValueError(f"layers {unknown or '[]'} are not layer names ({', '.join(L.ALL)})")
        return v

    def writable(self) -> bool:
        return self.rest_token is not None and bool(self.rest_token.get_secret_value())


class FoxgloveSettings(ServiceSettings):
    """Everything the bridge process reads at start."""

    http: HttpSettings = HttpSettings(port=8084)
    foxglove: FoxgloveParams = FoxgloveParams()
