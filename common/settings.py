"""Settings models shared by the services: transport, and the tunable tree the fuser owns.

The tunable tree (:class:`Tunables`) is the ``body`` of the ``Config`` message: the fuser validates
every change as a whole and publishes it; the segmenter reads its part from there.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from common.classes import DEFAULT_SCORES, NAMES
from common.keys import CHUNK_PATTERN

WEIGHT_TOL = 1e-6
LogLevel = Literal["debug", "info", "warning", "error"]


class ZenohSettings(BaseModel):
    """How a process joins Zenoh. Multicast scouting is off unless asked for; endpoints are explicit."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["client", "peer", "router"] = "client"
    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    gossip: bool = False
    lease_ms: int = Field(3000, ge=500, description="link lease [ms]: how fast a frozen peer is noticed")
    connect_timeout_ms: int = Field(10000, ge=-1, description="client: how long to wait for the router [ms]")


class HttpSettings(BaseModel):
    """Where a service answers HTTP (``/health`` for compose healthchecks; the fuser's API)."""

    model_config = ConfigDict(extra="forbid")

    host: str = "127.0.0.1"
    port: int = Field(ge=0, le=65535)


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

    half_life_s: float = Field(2.0, gt=0.0, le=3600.0, description="class evidence halves every this long [s]")
    min_evidence: float = Field(0.05, ge=0.0, le=1e6, description="cells with less total evidence have no class")


class SegmenterTunables(BaseModel):
    """The density switch: tier thresholds (shares of dense-class pixels), hysteresis and dwell."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    dense_above: float = Field(0.50, gt=0.0, lt=1.0)
    sparse_below: float = Field(0.25, gt=0.0, lt=1.0)
    hysteresis: float = Field(0.03, ge=0.0, lt=0.25)
    min_dwell_s: float = Field(1.0, ge=0.0)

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


class ServiceSettings(BaseSettings):
    """Settings every service process has; read from ``TTA_*`` environment variables.

    Nested values use ``__``: ``TTA_ZENOH__CONNECT='["tcp/10.0.0.2:7447"]'``.
    """

    model_config = SettingsConfigDict(env_prefix="TTA_", env_nested_delimiter="__", extra="ignore")

    robot: str = Field("robot", pattern=CHUNK_PATTERN)
    log_level: LogLevel = Field("info", description="logging level of the process")
    zenoh: ZenohSettings = ZenohSettings()
    stale_after_s: float = Field(0.5, gt=0.0, description="a stream is stale after this long without data [s]")
    health_period_s: float = Field(1.0, gt=0.0, le=60.0, description="health publication period [s]")
    watchdog_s: float = Field(5.0, gt=0.0, le=3600.0, description="a worker loop that has not turned for this "
                              "long makes the service report down (HTTP /health 503) [s]")

