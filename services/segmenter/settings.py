"""Segmenter settings (env ``TTA_*``; e.g. ``TTA_SEGMENTER__MODEL_PATH=/opt/tta/models/x.onnx``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from common.settings import HttpSettings, ServiceSettings

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "models" / "prototype.onnx"


class SegmenterParams(BaseModel):
    """Which model runs and how."""

    model_config = ConfigDict(extra="forbid")

    model_path: Path = DEFAULT_MODEL
    threads: int = Field(2, ge=1, description="onnxruntime intra-op threads")


class SegmenterSettings(ServiceSettings):
    """Everything the segmenter process reads at start; its tunables arrive on ``config``."""

    http: HttpSettings = HttpSettings(port=8082)
    segmenter: SegmenterParams = SegmenterParams()
