"""The fuser's REST surface (DESIGN.md section 7), assembled: fleet health, tunables, maps, metrics,
dashboard. Routes are in :mod:`services.fuser.routes`, dependencies in :mod:`services.fuser.deps`, models in
:mod:`services.fuser.schemas`."""

from __future__ import annotations

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from common.errors import ConfigError, StateWriteError
from services.fuser.deps import require_read
from services.fuser.routes import config, dashboard, health, maps, metrics

api_router = APIRouter(dependencies=[Depends(require_read)])
for _module in (health, config, maps, metrics, dashboard):
    api_router.include_router(_module.router)


def settings_validation_error(request: Request, exc: ValidationError) -> JSONResponse:
    """A tunables tree that does not validate -> 422, shaped like FastAPI's request validation errors
    (``loc`` under ``body``) so that clients read both the same way."""
    detail = [{"loc": ["body", *err["loc"]], "msg": err["msg"], "type": err["type"]}
              for err in exc.errors(include_url=False, include_input=False)]
    return JSONResponse({"detail": detail}, status_code=422)


def config_error(request: Request, exc: ConfigError) -> JSONResponse:
    """An unusable configuration value -> 422 with its message."""
    return JSONResponse({"detail": str(exc)}, status_code=422)


def state_write_error(request: Request, exc: StateWriteError) -> JSONResponse:
    """Tunables that could not be persisted (disk full, I/O error) -> 507; nothing was applied."""
    return JSONResponse({"detail": str(exc)}, status_code=507)


def install_error_handlers(app: FastAPI) -> None:
    """Turn settings errors raised by the service into HTTP errors, in this one place."""
    # the mapping add_exception_handler writes to; unlike that method it is typed for handlers of one class
    app.exception_handlers[ValidationError] = settings_validation_error
    app.exception_handlers[ConfigError] = config_error
    # a ConfigError too: Starlette looks handlers up along the MRO, so this more specific one wins
    app.exception_handlers[StateWriteError] = state_write_error
