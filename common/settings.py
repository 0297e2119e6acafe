"""Settings models shared by the services: transport, and the tunable tree the fuser owns.

The tunable tree (:class:`Tunables`) is the ``body`` of the ``Config`` message: the fuser validates
every change as a whole and publishes it; the segmenter reads its part from there.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, FilePath, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from common.classes import DEFAULT_SCORES, NAMES
from common.errors import ConfigError
from common.keys import CHUNK_PATTERN

WEIGHT_TOL = 1e-6
LogLevel = Literal["debug", "info", "warning", "error"]


#: Endpoint schemes that run over TLS and so take the ``transport.link.tls`` settings.
TLS_SCHEMES = ("tls/",)


class ZenohSettings(BaseModel):
    """How a process joins Zenoh. Multicast scouting is off unless asked for; endpoints are explicit.

    Security is off by default (plain ``tcp/``). TLS: ``tls/`` endpoints, the CA that signed the other
    side's certificate, and for a listener its own certificate; with ``tls_mtls`` the connecting side
    presents a certificate too (its common name can name it in the router's access control).
    User/password: ``user`` with ``password`` or ``password_file`` when connecting; ``users_file``
    (``user:password`` lines) when listening. Every file must exist when the settings are read.
    """

    model_config = ConfigDict(extra="forbid")

    mode: Literal["client", "peer", "router"] = "client"
    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    gossip: bool = False
    lease_ms: int = Field(3000, ge=500, description="link lease [ms]: how fast a frozen peer is noticed")
    connect_timeout_ms: int = Field(10000, ge=-1, description="client: how long to wait for the router [ms]")
    tls_root_ca: FilePath | None = Field(
        None, description="PEM CA that signed the router's certificate (and, with tls_mtls, the clients')")
    tls_listen_certificate: FilePath | None = Field(None, description="PEM certificate served on tls/ listen endpoints")
    tls_listen_private_key: FilePath | None = Field(None, description="PEM private key of tls_listen_certificate")
    tls_connect_certificate: FilePath | None = Field(
        None, description="PEM client certificate presented when connecting (needs tls_mtls)")
    tls_connect_private_key: FilePath | None = Field(None, description="PEM private key of tls_connect_certificate")
    tls_mtls: bool = Field(False, description="mutual TLS: present (connecting) / require (listening) certificates")
    user: str | None = Field(None, min_length=1, description="user name presented to the router (usrpwd)")
    password: SecretStr | None = Field(None, description="password of user (env TTA_ZENOH__PASSWORD)")
    password_file: FilePath | None = Field(None, description="file holding the password of user")
    users_file: FilePath | None = Field(
        None, description="listening side: file of user:password lines that connecting sessions must match")

    @model_validator(mode="after")
    def _security_consistent(self) -> ZenohSettings:
        def tls(endpoints: list[str]) -> list[str]:
            return [e for e in endpoints if e.startswith(TLS_SCHEMES)]

        tls_connect, tls_listen = tls(self.connect), tls(self.listen)
        pairs = (("tls_listen_certificate", "tls_listen_private_key"),
                 ("tls_connect_certificate", "tls_connect_private_key"))
        for cert, key in pairs:
            if (getattr(self, cert) is None) != (getattr(self, key) is None):
                raise ValueError(f"{cert} and {key} go together: set both or neither")
        if tls_connect and self.tls_root_ca is None:
            raise ValueError(f"connect endpoint {tls_connect[0]} uses TLS but tls_root_ca is not set "
                             "(the CA that signed the router's certificate)")
        if tls_listen and self.tls_listen_certificate is None:
            raise ValueError(f"listen endpoint {tls_listen[0]} uses TLS but tls_listen_certificate and "
                             "tls_listen_private_key are not set")
        if self.tls_connect_certificate is not None and not self.tls_mtls:
            raise ValueError("tls_connect_certificate is only presented with mutual TLS: set tls_mtls=true")
        if self.tls_mtls and tls_connect and self.tls_connect_certificate is None:
            raise ValueError("tls_mtls with a tls/ connect endpoint needs tls_connect_certificate and "
                             "tls_connect_private_key")
        if self.tls_mtls and tls_listen and self.tls_root_ca is None:
            raise ValueError("tls_mtls with a tls/ listen endpoint needs tls_root_ca to verify the clients' "
                             "certificates")
        if self.password is not None and not self.password.get_secret_value():
            raise ValueError("password is empty")
        if self.password is not None and self.password_file is not None:
            raise ValueError("password and password_file are exclusive: set one")
        has_password = self.password is not None or self.password_file is not None
        if has_password and self.user is None:
            raise ValueError("a password (password or password_file) needs a user")
        if self.user is not None and not has_password:
            raise ValueError(f"user {self.user!r} needs a password (password or password_file)")
        if self.users_file is not None and self.mode == "client":
            raise ValueError("users_file is for a listening router or peer; a client sets user and password")
        return self

    def usrpwd_password(self) -> str | None:
        """The password to present, from ``password`` or ``password_file``; None without user/password.

        Raises ConfigError when the password file cannot be read or is empty.
        """
        if self.password is not None:
            return self.password.get_secret_value()
        if self.password_file is None:
            return None
        try:
            pw = self.password_file.read_text().strip()
        except OSError as e:
            raise ConfigError(f"password file {self.password_file}: {e}") from e
        if not pw:
            raise ConfigError(f"password file {self.password_file} is empty")
        return pw


class HttpSettings(BaseModel):
    """Where a service answers HTTP (``/health`` for compose healthchecks; the fuser's API)."""

    model_config = ConfigDict(extra="forbid")

    host: str = "127.0.0.1"
    port: int = Field(ge=0, le=65535)
    max_body_bytes: int = Field(1 << 20, ge=1024, le=1 << 30, description="larger request bodies are refused "
                                "with 413 before they are read [bytes]")


class FeatureWeights(BaseModel):
    """Weights of the three geometric scores in T_g; they must sum to 1."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    slope: float = Field(1 / 3, ge=0.0, le=1.0)
    step: float = Field(1 / 3, ge=0.0, le=1.0)
    roughness: float = Field(1 / 3, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _sum_to_one(self) -> FeatureWeights:
        total = self.slope + self.step + self.roughness
        if abs(total - 1.0) > WEIGHT_TOL:
            raise ValueError(f"weights slope + step + roughness must sum to 1 (got {total:.9g})")
        return self


class TraversabilitySettings(BaseModel):
    """Critical values [deg, m, m] of the geometric features, their weights, and the veto."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    slope_critical_deg: float = Field(30.0, ge=0.01, le=90.0)
    step_critical_m: float = Field(0.15, ge=1e-4, le=10.0)
    roughness_critical_m: float = Field(0.05, ge=1e-4, le=10.0)
    weights: FeatureWeights = FeatureWeights()
    hard_veto: bool = Field(True, description="T_g = 0 where any feature is above its critical value")


class FusionSettings(BaseModel):
    """How T_g and T_a combine into T_f."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["weighted_mean", "min", "max"] = "weighted_mean"
    geometry: Literal["estimate", "lower_bound"] = Field(
        "estimate", description="the T_g that enters T_f: of the features as mapped, or of the features at the "
                                "95 % bound of each cell's height noise (t_geometric_lower): an unsure cell is "
                                "then never scored as confidently traversable")
    w_geometric: float = Field(0.5, ge=0.0, le=1.0)
    w_appearance: float = Field(0.5, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _sum_to_one(self) -> FusionSettings:
        total = self.w_geometric + self.w_appearance
        if abs(total - 1.0) > WEIGHT_TOL:
            raise ValueError(f"w_geometric + w_appearance must sum to 1 (got {total:.9g})")
        return self


def _score(name: str) -> Any:
    return Field(DEFAULT_SCORES[name], ge=0.0, le=1.0, description=f"T_a of class {name}")


class ClassScores(BaseModel):
    """Appearance score T_a in [0, 1] per terrain class (field order = class id)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sky: float = _score("sky")
    vegetation: float = _score("vegetation")
    objects: float = _score("objects")
    person: float = _score("person")
    pavement: float = _score("pavement")
    vehicle: float = _score("vehicle")
    mud: float = _score("mud")
    house: float = _score("house")
    asphalt_road: float = _score("asphalt_road")
    smooth_road: float = _score("smooth_road")
    rough_road: float = _score("rough_road")
    very_rough_road: float = _score("very_rough_road")
    low_grass: float = _score("low_grass")


class AppearanceSettings(BaseModel):
    """How per-cell class evidence from the cameras accumulates and fades."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    half_life_s: float = Field(2.0, ge=0.01, le=3600.0, description="class evidence halves every this long [s]")
    min_evidence: float = Field(0.05, ge=0.0, le=1e3, description="cells with less total evidence have no class "
                                "(0: any evidence; otherwise at least 1e-6, one thousandth of a pixel's weight)")

    @field_validator("min_evidence")
    @classmethod
    def _meaningful_evidence(cls, v: float) -> float:
        if 0.0 < v < 1e-6:
            raise ValueError(f"min_evidence {v!r} is below any evidence a pixel adds: use 0 or at least 1e-6")
        return v


class SegmenterTunables(BaseModel):
    """The density switch: tier thresholds (shares of dense-class pixels), hysteresis and dwell."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    dense_above: float = Field(0.50, gt=0.0, lt=1.0)
    sparse_below: float = Field(0.25, gt=0.0, lt=1.0)
    hysteresis: float = Field(0.03, ge=0.0, lt=0.25)
    min_dwell_s: float = Field(1.0, ge=0.0, le=3600.0, description="a tier is held at least this long [s]")

    @model_validator(mode="after")
    def _ordered(self) -> SegmenterTunables:
        if not self.sparse_below < self.dense_above:
            raise ValueError(f"sparse_below ({self.sparse_below}) must be below dense_above ({self.dense_above})")
        return self


class Tunables(BaseModel):
    """Everything that can change at run time; the body of ``tta/<robot>/config``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    traversability: TraversabilitySettings = TraversabilitySettings()
    fusion: FusionSettings = FusionSettings()
    class_scores: ClassScores = ClassScores()
    appearance: AppearanceSettings = AppearanceSettings()
    segmenter: SegmenterTunables = SegmenterTunables()

    def class_score_table(self) -> list[float]:
        """Scores indexed by class id (0-12)."""
        return [float(getattr(self.class_scores, n)) for n in NAMES]


def merge_patch(base: dict[str, Any], patch: dict[str, Any]) -> dict[str, Any]:
    """Recursive merge of a partial update into a settings tree (RFC 7386 without deletion)."""
    out = dict(base)
    for k, v in patch.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_patch(out[k], v)
        else:
            out[k] = v
    return out


def apply_patch(current: Tunables, patch: dict[str, Any]) -> Tunables:
    """Validate ``current`` updated by ``patch`` as a whole; raises pydantic.ValidationError."""
    return Tunables.model_validate(merge_patch(current.model_dump(), patch))


class MessageLimits(BaseModel):
    """Largest messages a service accepts (clouds: ``mapper.max_points``); larger ones are rejected as
    ``too_large`` before any work is done on them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_pixels: int = Field(4096 * 4096, ge=1, le=1 << 28, description="pixels (H x W) of an image or stereo pair")
    max_cells: int = Field(4096 * 4096, ge=1, le=1 << 28, description="cells (nx x ny) of a grid map")
    max_layers: int = Field(64, ge=1, le=1024, description="layers of a grid map")


class ServiceSettings(BaseSettings):
    """Settings every service process has; read from ``TTA_*`` environment variables.

    Nested values use ``__``: ``TTA_ZENOH__CONNECT='["tcp/10.0.0.2:7447"]'``.
    """

    model_config = SettingsConfigDict(env_prefix="TTA_", env_nested_delimiter="__", extra="ignore")

    robot: str = Field("robot", pattern=CHUNK_PATTERN)
    log_level: LogLevel = Field("info", description="logging level of the process")
    zenoh: ZenohSettings = ZenohSettings()
    stale_after_s: float = Field(0.5, ge=0.01, le=3600.0, description="a stream is stale after this long without "
                                 "data [s]")
    health_period_s: float = Field(1.0, ge=0.01, le=60.0, description="health publication period [s]")
    limits: MessageLimits = MessageLimits()
    max_streams: int = Field(64, ge=1, le=4096, description="most named streams (sensors, cameras) a service "
                             "tracks; messages of further names are rejected")
    forget_stream_after_s: float = Field(60.0, gt=0.0, le=86400.0, description="a stream silent this long is "
                                         "forgotten (no longer reported stale) [s]")
    watchdog_s: float = Field(5.0, ge=0.1, le=3600.0, description="a worker loop that has not turned for this "
                              "long makes the service report down (HTTP /health 503) [s]")

