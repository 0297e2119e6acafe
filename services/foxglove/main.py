"""Foxglove bridge process: ``python -m services.foxglove`` (settings from ``TTA_*`` environment variables,
the bridge's own under ``TTA_FOXGLOVE__``)."""

from __future__ import annotations

from fastapi import FastAPI

from services.foxglove.service import FoxgloveBridge
from services.foxglove.settings import FoxgloveSettings
from services.runtime import create_app, serve


def build_app(settings: FoxgloveSettings) -> FastAPI:
    return create_app(lambda session: FoxgloveBridge(session, settings), settings, "tta foxglove bridge")


def main() -> None:
    settings = FoxgloveSettings()
    serve(build_app(settings), settings, settings.http)
