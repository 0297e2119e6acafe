"""Segmenter settings (env ``TTA_*``), static for the life of the process; its tunables arrive on ``config``.

The model slots, one per density tier, are configuration::

    TTA_SEGMENTER__SLOTS__DENSE='{"models": [{"path": "ddrnet23_slim.int8.onnx"}]}'
    TTA_SEGMENTER__SLOTS_FILE=/etc/tta/slots.toml        # or .json: {"sparse": {...}, "moderate": ...}

A relative model path is taken inside ``models_dir`` (the repository's ``models/`` by default).
``model_path`` is the foundation's single-model setting: when set, that one model serves every tier.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Final, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from common.classes import NAMES
from common.errors import ConfigError
from common.settings import HttpSettings, ServiceSettings

MODELS_DIR: Final = Path(__file__).resolve().parents[2] / "models"
DEFAULT_MODEL: Final = MODELS_DIR / "prototype.onnx"
IMAGENET_MEAN: Final = (0.485, 0.456, 0.406)
IMAGENET_STD: Final = (0.229, 0.224, 0.225)

Tier = Literal["sparse", "moderate", "dense"]
TIERS: Final[tuple[Tier, ...]] = ("sparse", "moderate", "dense")


class ModelSpec(BaseModel):
    """One ONNX file of a slot and how to feed it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    path: Path
    input_size: tuple[int, int] | None = Field((240, 320), description="(H, W) frames are resized to [px]; "
                                               "null: the model's fixed size or the frame's own")
    mean: tuple[float, float, float] | None = Field(IMAGENET_MEAN, description="after /255; null: none")
    std: tuple[float, float, float] | None = Field(IMAGENET_STD, description="after /255; null: none")
    classes: tuple[str, ...] = Field(NAMES, description="class name of each output channel, in order")

    @field_validator("classes")
    @classmethod
    def _permutation(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if sorted(v) != sorted(NAMES):
            raise ValueError(f"must name each of the 13 classes once: {', '.join(NAMES)}")
        return v


class SlotSpec(BaseModel):
    """A tier's models; with several, their class probabilities are averaged."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    models: tuple[ModelSpec, ...] = Field(min_length=1)


def _slot(*names: str, size: tuple[int, int] = (240, 320)) -> SlotSpec:
    return SlotSpec(models=tuple(ModelSpec(path=Path(n), input_size=size) for n in names))


class Slots(BaseModel):
    """The three tiers of the density switch; a ``null`` slot is left empty (its tier falls back)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: sparse and moderate at 0.75 of the default input size: more accurate there, and faster
    #: (docs/segmentation.md, "Input sizes and the multi-scale dense slot")
    sparse: SlotSpec | None = _slot("denseaspp_mbv2.int8.onnx", size=(184, 240))
    moderate: SlotSpec | None = _slot("denseaspp_mbv2.int8.onnx", "ddrnet23_slim.int8.onnx", size=(184, 240))
    #: a multi-scale slot: both networks at the default input size and at 0.75 of it, DDRNet also at 1.5
    #: (averaged at 240x320; docs/segmentation.md, "Input sizes and the multi-scale dense slot")
    dense: SlotSpec | None = SlotSpec(models=(
        _slot("denseaspp_mbv2.int8.onnx", "ddrnet23_slim.int8.onnx").models
        + _slot("denseaspp_mbv2.int8.onnx", "ddrnet23_slim.int8.onnx", size=(184, 240)).models
        + _slot("ddrnet23_slim.int8.onnx", size=(360, 480)).models))

    def get(self, tier: Tier) -> SlotSpec | None:
        return getattr(self, tier)  # type: ignore[no-any-return]


def read_slots_file(path: Path) -> Slots:
    """A JSON or TOML file holding a :class:`Slots` tree; raises ConfigError naming the file."""
    try:
        text = path.read_text()
        raw = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
        return Slots.model_validate(raw)
    except (OSError, ValueError) as e:
        raise ConfigError(f"slots file {path}: {e}") from e


class SegmenterParams(BaseModel):
    """Which models run and how."""

    model_config = ConfigDict(extra="forbid")

    slots: Slots = Slots()
    slots_file: Path | None = Field(None, description="JSON/TOML slots tree; replaces `slots` when set")
    models_dir: Path = MODELS_DIR
    model_path: Path | None = Field(None, description="one model (the prototype's layout: /255, no mean/std) "
                                    "for every tier; overrides the slots")
    threads: int = Field(2, ge=1, description="onnxruntime intra-op threads per model")

    def resolved_slots(self) -> dict[Tier, SlotSpec | None]:
        """The slot of each tier, model paths made absolute; raises ConfigError for a bad slots file."""
        if self.model_path is not None:
            one = SlotSpec(models=(ModelSpec(path=self.model_path, input_size=None, mean=None, std=None),))
            return {t: one for t in TIERS}
        slots = read_slots_file(self.slots_file) if self.slots_file is not None else self.slots
        out: dict[Tier, SlotSpec | None] = {}
        for t in TIERS:
            spec = slots.get(t)
            out[t] = None if spec is None else SlotSpec(models=tuple(
                m.model_copy(update={"path": self.models_dir / m.path}) for m in spec.models))
        return out


class SegmenterSettings(ServiceSettings):
    """Everything the segmenter process reads at start; its tunables arrive on ``config``."""

    http: HttpSettings = HttpSettings(port=8082)
    segmenter: SegmenterParams = SegmenterParams()
