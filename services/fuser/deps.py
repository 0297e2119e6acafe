"""Dependencies of the fuser's REST routes: the running service, and who may read and write."""

from __future__ import annotations

import ipaddress
import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.fuser.service import Fuser

#: The write scheme; declared on writes in the OpenAPI schema. ``auto_error=False``: a missing header is a 401
#: raised by :func:`require_token` (HTTPBearer's own would be a 403).
bearer = HTTPBearer(auto_error=False)


def get_fuser(request: Request) -> Fuser:
    """The running fuser; 503 until the app's lifespan has started it."""
    fuser: Fuser | None = getattr(request.app.state, "service", None)
    if fuser is None:
        raise HTTPException(503, "fuser is starting")
    return fuser


FuserDep = Annotated[Fuser, Depends(get_fuser)]


def require_token(request: Request,
                  cred: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> None:
    """Writes need ``Authorization: Bearer <token>``: 401 without one, 403 with a wrong one or when no token is
    configured (``app.state.write_token`` is None)."""
    expected: str | None = request.app.state.write_token
    if cred is None:
        raise HTTPException(401, "missing bearer token", headers={"WWW-Authenticate": "Bearer"})
    if expected is None:
        raise HTTPException(403, "writes are disabled: no API token is configured (TTA_API_TOKEN)")
    if not secrets.compare_digest(cred.credentials.encode(), expected.encode()):
        raise HTTPException(403, "invalid token")


def require_read(request: Request) -> None:
    """Reads follow ``app.state.read_access``: ``open``, ``loopback`` (open to loopback clients, others need the
    token) or ``token``.

    Reads are open by default, so the OpenAPI schema declares no security for them; the header is
    read here directly rather than through :data:`bearer`.
    """
    mode = request.app.state.read_access
    if mode == "open" or (mode == "loopback" and is_loopback(request.client.host if request.client else "")):
        return
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    cred = HTTPAuthorizationCredentials(scheme=scheme, credentials=token) if scheme.lower() == "bearer" else None
    require_token(request, cred)


def is_loopback(host: str) -> bool:
    """Whether a client address is this machine (an IP literal, or a name a test client uses)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host in ("localhost", "testclient")  # starlette's TestClient calls itself "testclient"
