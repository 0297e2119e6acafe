"""Fuser settings (env ``TTA_*``). The REST write token comes from ``TTA_API_TOKEN`` or a file."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator

from common import layers as L
from common.errors import ConfigError
from common.preview import DEFAULT_LAYERS
from common.settings import HttpSettings, ServiceSettings


class FuserParams(BaseModel):
    """Where the tunables persist, where an initial tree may come from, and health ageing."""

    model_config = ConfigDict(extra="forbid")

    state_path: Path | None = Field(None, description="tunables persisted here (JSON) and reloaded at start")
    initial_config: Path | None = Field(None, description="JSON or TOML tunables applied at start (partial)")
    token_file: Path | None = Field(None, description="file holding the REST write token")
    service_timeout_s: float = Field(3.0, gt=0.0, le=3600.0, description="a service is down after this long silent")
    config_republish_s: float = Field(5.0, gt=0.0, le=3600.0, description="the config is published again this "
                                      "often, so a subscriber that missed a change catches up [s]")
    preview_rate_hz: float = Field(2.0, ge=0.0, le=100.0, description="map/fused/preview (quantised, compressed "
                                   "for remote links) at most this often; 0: not published (still answers gets) [Hz]")
    preview_layers: list[str] = Field(list(DEFAULT_LAYERS), min_length=1, description="layers of the published "
                                      "preview (a get may ask for others with layers=...)")
    read_access: Literal["open", "loopback", "token"] = Field(
        "loopback", description="reads (maps, health, config, dashboard): open to all, open to loopback "
                                "clients only (others need the token), or token only")


    @field_validator("preview_layers")
    @classmethod
    def _known_layers(cls, v: list[str]) -> list[str]:
        unknown = sorted(set(v) - set(L.ALL))
        if unknown:
            raise ValueError(f"unknown layers {unknown}; known: {list(L.ALL)}")
        return v


class FuserSettings(ServiceSettings):
    """Everything the fuser process reads at start."""

    http: HttpSettings = HttpSettings(port=8080)
    fuser: FuserParams = FuserParams()
    api_token: SecretStr | None = Field(None, description="REST write token (env TTA_API_TOKEN)")

    def write_token(self) -> str | None:
        """The configured write token, from the environment or the token file; None = writes disabled."""
        if self.api_token is not None and self.api_token.get_secret_value():
            return self.api_token.get_secret_value()
        if self.fuser.token_file is not None:
            try:
                tok = self.fuser.token_file.read_text().strip()
            except OSError as e:
                raise ConfigError(f"token file {self.fuser.token_file}: {e}") from e
            return tok or None
        return None
