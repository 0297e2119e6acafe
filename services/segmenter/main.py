"""Segmenter process: ``python -m services.segmenter`` (settings from ``TTA_*`` environment variables)."""

from __future__ import annotations

from fastapi import FastAPI

from services.runtime import create_app, serve
from services.segmenter.service import Segmenter
from services.segmenter.settings import SegmenterSettings


def build_app(settings: SegmenterSettings) -> FastAPI:
    return create_app(lambda session: Segmenter(session, settings), settings, "tta segmenter")


def main() -> None:
    settings = SegmenterSettings()
    serve(build_app(settings), settings, settings.http)
