"""Mapper process: ``python -m services.mapper`` (settings from ``TTA_*`` environment variables)."""

from __future__ import annotations

from fastapi import FastAPI

from services.mapper.service import Mapper
from services.mapper.settings import MapperSettings
from services.runtime import create_app, serve


def build_app(settings: MapperSettings) -> FastAPI:
    return create_app(lambda session: Mapper(session, settings), settings, "tta mapper")


def main() -> None:
    settings = MapperSettings()
    serve(build_app(settings), settings, settings.http)
