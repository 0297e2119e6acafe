"""Fuser process: ``python -m services.fuser`` (settings from ``TTA_*`` environment variables)."""

from __future__ import annotations

import logging

from fastapi import FastAPI

from services.fuser.api import api_router, install_error_handlers
from services.fuser.service import Fuser
from services.fuser.settings import FuserSettings
from services.runtime import create_app, serve

log = logging.getLogger(__name__)


def build_app(settings: FuserSettings) -> FastAPI:
    """The fuser's app: its REST API (``/health`` is the fleet view) on a fuser started by the lifespan."""
    app = create_app(lambda session: Fuser(session, settings), settings, "tta fuser",
                     routers=(api_router,), own_health=False)
    install_error_handlers(app)
    app.state.write_token = settings.write_token()
    app.state.read_access = settings.fuser.read_access
    if app.state.write_token is None:
        log.warning("no API token configured (TTA_API_TOKEN): REST writes are refused")
    return app


def main() -> None:
    """Run the fuser until SIGINT/SIGTERM."""
    settings = FuserSettings()
    serve(build_app(settings), settings, settings.http)
