"""``GET /config`` and ``PATCH /config``: the tunables the fuser owns and publishes."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from services.fuser.deps import FuserDep, require_token
from services.fuser.schemas import ConfigResponse, TunablesPatch

router = APIRouter(tags=["config"])


@router.get("/config", response_model=ConfigResponse)
def get_config(fuser: FuserDep) -> ConfigResponse:
    """The current tunables and their version."""
    t, v = fuser.store.current()
    return ConfigResponse(version=v, body=t)


@router.patch("/config", response_model=ConfigResponse, dependencies=[Depends(require_token)],
              responses={400: {"description": "body is not JSON"}, 401: {"description": "no token"},
                         403: {"description": "wrong token, or writes disabled"},
                         507: {"description": "the tunables could not be persisted (disk full, I/O error); "
                                              "nothing changed"}})
def patch_config(update: TunablesPatch, fuser: FuserDep) -> ConfigResponse:
    """Merge a partial update into the tunables, validate the whole tree, persist it, publish it and bump the
    version.

    A tree that does not validate changes nothing and is answered 422 naming the offending fields. A tree
    that cannot be written to the state file (``StateWriteError``) changes nothing either, the version
    included, and is answered 507 with ``{"detail": "..."}`` naming the file and the error (mapped in
    ``services.fuser.api.install_error_handlers``).
    """
    t, v = fuser.patch_config(update.model_dump(exclude_unset=True))
    return ConfigResponse(version=v, body=t)
