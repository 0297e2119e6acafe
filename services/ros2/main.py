"""ROS 2 bridge process: ``python -m services.ros2`` (settings from ``TTA_*`` environment variables,
the bridge's own under ``TTA_ROS2__``)."""

from __future__ import annotations

from fastapi import FastAPI

from services.ros2.service import Ros2Bridge
from services.ros2.settings import Ros2Settings
from services.runtime import create_app, serve


def build_app(settings: Ros2Settings) -> FastAPI:
    return create_app(lambda session: Ros2Bridge(session, settings), settings, "tta ros2 bridge")


def main() -> None:
    settings = Ros2Settings()
    serve(build_app(settings), settings, settings.http)
