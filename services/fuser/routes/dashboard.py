"""``GET /`` and ``GET /dashboard.js``: the live dashboard, static files polling this API."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

STATIC = Path(__file__).resolve().parent.parent / "static"

router = APIRouter(include_in_schema=False)


@router.get("/")
def dashboard() -> FileResponse:
    """The dashboard page."""
    return FileResponse(STATIC / "index.html")


@router.get("/dashboard.js")
def dashboard_js() -> FileResponse:
    """The dashboard's script."""
    return FileResponse(STATIC / "dashboard.js", media_type="text/javascript")
