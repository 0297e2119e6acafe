"""What every service process shares: counters, stream staleness, health on Zenoh and HTTP, the
worker thread, and the FastAPI app with its lifespan.

A service subclasses :class:`Service`, implements :meth:`Service.step` (one pass over its inboxes)
and :meth:`Service.status`, and is started by :func:`serve`.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator, Sequence
from contextlib import asynccontextmanager
from typing import Any, Literal, TypeVar

import uvicorn
import zenoh
from fastapi import APIRouter, FastAPI, Request, Response
from fastapi.routing import APIRoute
from pydantic import BaseModel, Field
from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from common import keys
from common.errors import InvalidInput, TerrainError
from common.messages import GridMap, Health, Image, SemanticImage, StereoPair, encode
from common.messages import Status as Status  # re-exported: the services import it from the kit
from common.settings import HttpSettings, MessageLimits, ServiceSettings
from common.transport import MSGPACK, Received, open_session, publisher, queryable, token

log = logging.getLogger(__name__)
R = TypeVar("R")


class Counters:
    """Thread-safe named event counters (received, rejected, rejected.<kind>, published, ...)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}

    def inc(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + n

    def set(self, name: str, value: int) -> None:
        with self._lock:
            self._counts[name] = value

    def get(self, name: str) -> int:
        with self._lock:
            return self._counts.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)


class Streams:
    """Last valid arrival per named stream, and whether it is stale (``stale_after_s``)."""

    def __init__(self, stale_after_s: float, clock: Callable[[], float] = time.monotonic, max_names: int = 64,
                 forget_after_s: float = float("inf")) -> None:
        self.stale_after_s = stale_after_s
        self.max_names = max_names
        self.forget_after_s = forget_after_s
        self._clock = clock
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def seen(self, name: str, t: float | None = None) -> None:
        with self._lock:
            self._last[name] = self._clock() if t is None else t

    def admit(self, name: str) -> None:
        """Check that ``name`` may be tracked: known already, or room for one more.

        :raises InvalidInput: ``max_names`` streams are tracked (kind ``too_many_streams``): a flood of new
            names cannot grow the service's per-name state.
        """
        with self._lock:
            if name in self._last or len(self._last) < self.max_names:
                return
        raise InvalidInput(name, f"{self.max_names} streams are tracked already", "too_many_streams")

    def expire(self) -> list[str]:
        """Forget the streams silent for longer than ``forget_after_s``; returns their names."""
        now = self._clock()
        with self._lock:
            gone = [n for n, t in self._last.items() if now - t > self.forget_after_s]
            for n in gone:
                del self._last[n]
        return gone

    def age_s(self, name: str) -> float | None:
        with self._lock:
            t = self._last.get(name)
        return None if t is None else self._clock() - t

    def fresh(self, name: str) -> bool:
        age = self.age_s(name)
        return age is not None and age <= self.stale_after_s

    def names(self, prefix: str = "") -> list[str]:
        with self._lock:
            return sorted(n for n in self._last if n.startswith(prefix))

    def any_fresh(self, prefix: str) -> bool:
        return any(self.fresh(n) for n in self.names(prefix))

    def report(self) -> dict[str, dict[str, Any]]:
        """``{name: {"age_s": float, "state": "ok" | "stale"}}`` for the health message."""
        out = {}
        for n in self.names():
            age = self.age_s(n)
            out[n] = {"age_s": round(age, 3) if age is not None else None,
                      "state": "ok" if self.fresh(n) else "stale"}
        return out


class RejectLog:
    """Counts rejected messages by kind and logs the first of each kind (then every 100th)."""

    def __init__(self, counters: Counters, service: str) -> None:
        self._counters = counters
        self._service = service

    def __call__(self, key: str, err: TerrainError) -> None:
        kind = getattr(err, "kind", type(err).__name__)
        self._counters.inc("rejected")
        name = f"rejected.{kind}"
        self._counters.inc(name)
        n = self._counters.get(name)
        if n == 1 or n % 100 == 0:
            log.warning("%s rejected a message on %s (%s, %d so far): %s", self._service, key, kind, n, err)

    def internal(self, key: str, err: BaseException) -> None:
        """An unexpected exception while handling a message: counted as ``rejected.internal`` (and by the
        error's type), logged with its traceback the first time (then every 100th); the worker goes on."""
        kind = type(err).__name__
        self._counters.inc("rejected")
        self._counters.inc("rejected.internal")
        name = f"rejected.internal.{kind}"
        self._counters.inc(name)
        n = self._counters.get(name)
        if n == 1 or n % 100 == 0:
            log.error("%s: unexpected %s handling a message on %s (%d so far)", self._service, kind, key, n,
                      exc_info=err)


def check_size(msg: object, limits: MessageLimits) -> None:
    """Refuse an image, stereo pair, semantic image or grid map beyond ``limits``.

    :raises InvalidInput: kind ``too_large``.
    """
    if isinstance(msg, Image):
        what, n, cap = "image", int(msg.rgb.shape[0] * msg.rgb.shape[1]), limits.max_pixels
    elif isinstance(msg, SemanticImage):
        what, n, cap = "semantic image", int(msg.classes.shape[0] * msg.classes.shape[1]), limits.max_pixels
    elif isinstance(msg, StereoPair):
        what, n, cap = "stereo pair", int(msg.left.shape[0] * msg.left.shape[1]), limits.max_pixels
    elif isinstance(msg, GridMap):
        if len(msg.layers) > limits.max_layers:
            raise InvalidInput("layers", f"{len(msg.layers)} layers, limit {limits.max_layers}", "too_large")
        what, n, cap = "grid", int(msg.shape[0] * msg.shape[1]), limits.max_cells
    else:
        return
    if n > cap:
        raise InvalidInput(what, f"{n} pixels or cells, limit {cap}", "too_large")


def check_name(name: str, what: str) -> str:
    """``name`` if it may stand as a key chunk (sensor and camera names become keys and stream names);
    :raises InvalidInput: otherwise (``kind`` ``name``)."""
    try:
        return keys.chunk(name, what)
    except ValueError as e:
        raise InvalidInput(what, str(e), "name") from None


class Service:
    """A service's processing loop on its own thread, with health published on Zenoh.

    Subclasses set ``name``, open their inboxes in ``__init__`` (waking ``self.wake``), and implement
    :meth:`step` and :meth:`status`.
    """

    name: str = "service"
    idle_wait_s: float = 0.1

    def __init__(self, session: zenoh.Session, settings: ServiceSettings) -> None:
        self.session = session
        self.settings = settings
        self.robot = settings.robot
        self.counters = Counters()
        self.streams = Streams(settings.stale_after_s, max_names=settings.max_streams,
                               forget_after_s=settings.forget_stream_after_s)
        self.reject = RejectLog(self.counters, self.name)
        self.wake = threading.Event()
        self.config_version = 0
        self.info: dict[str, Any] = {}
        self.beat_s = time.monotonic()  # the worker loop's last turn (the watchdog reads it)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    # --- to implement -------------------------------------------------------------------------
    def step(self) -> None:
        """Process whatever arrived; called after each wake-up (or every ``idle_wait_s``)."""
        raise NotImplementedError

    def status(self) -> tuple[Status, str]:
        """(status, detail) for health."""
        return "ok", ""

    def forget(self, stream: str) -> None:
        """Drop what is kept for a stream that has expired (publishers, switches, ...); none by default."""

    # --- the boundary ---------------------------------------------------------------------------
    def handle(self, item: Received, fn: Callable[[Received], R], default: R) -> R:
        """Run ``fn(item)`` for one message inside the boundary no message can cross: a TerrainError is
        a rejection by kind, anything else ``rejected.internal``; ``default`` is returned then, and the
        worker goes on with the next message."""
        try:
            return fn(item)
        except TerrainError as e:
            self.reject(item.key, e)
        except Exception as e:  # the boundary: a bug met by one message must not stop the service
            self.reject.internal(item.key, e)
        return default

    def stalled_s(self, now: float | None = None) -> float:
        """How long the worker loop has not turned [s] (0 while it keeps turning)."""
        age = (time.monotonic() if now is None else now) - self.beat_s
        return age if age > self.settings.watchdog_s else 0.0

    # --- health ---------------------------------------------------------------------------------
    def health(self) -> Health:
        stalled = self.stalled_s()
        status: Status
        if stalled:
            status, detail = "down", f"worker stalled for {stalled:.1f} s"
        else:
            status, detail = self.status()
        return Health(stamp_ns=time.time_ns(), frame_id="", service=self.name, status=status,
                      sensors=self.streams.report(), counters=self.counters.snapshot(),
                      config_version=self.config_version, detail=detail, info=dict(self.info))

    def _reply_health(self, params: dict[str, str]) -> tuple[bytes, zenoh.Encoding]:
        return encode(self.health()), MSGPACK

    def publish_health(self) -> Health:
        h = self.health()
        self._health_pub.put(encode(h))
        return h

    # --- threads --------------------------------------------------------------------------------
    def start(self) -> None:
        """Declare health (publisher, queryable, liveliness token) and start the threads."""
        self._health_pub = publisher(self.session, keys.health(self.robot, self.name), drop=False)
        self._health_q = queryable(self.session, keys.health(self.robot, self.name), self._reply_health)
        self._token = token(self.session, keys.alive(self.robot, self.name))
        for target, name in ((self._loop, "step"), (self._health_loop, "health")):
            t = threading.Thread(target=target, name=f"{self.name}-{name}", daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        self.wake.set()
        for t in self._threads:
            t.join(timeout=5.0)
        self._token.undeclare()
        self._health_q.undeclare()
        self._health_pub.undeclare()

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.beat_s = time.monotonic()
            self.wake.wait(self.idle_wait_s)
            self.wake.clear()
            if self._stop.is_set():
                break
            try:
                self.step()
                for name in self.streams.expire():
                    log.info("%s: forgetting stream %s (silent for over %.0f s)", self.name, name,
                             self.streams.forget_after_s)
                    self.forget(name)
            except Exception as e:  # last resort: a step that failed outside a message's boundary
                self.reject.internal("(step)", e)

    def _health_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.publish_health()
            except zenoh.ZError as e:  # the session is closing
                log.debug("health publication failed: %s", e)
            self._stop.wait(self.settings.health_period_s)


#: A value of ``Health.info``: a small scalar, or a name -> number table (the mapper's ``sources``).
InfoValue = str | int | float | bool | dict[str, int] | None


class SensorState(BaseModel):
    """One input stream of a health report: its age and whether it is fresh."""

    age_s: float | None = Field(description="time since the last valid message [s]; null if none yet")
    state: Literal["ok", "stale"]


class HealthResponse(BaseModel):
    """A service's health as JSON (the Health message without its header)."""

    service: str
    status: Status
    sensors: dict[str, SensorState]
    counters: dict[str, int]
    config_version: int
    detail: str
    info: dict[str, InfoValue] | None = None


class Ready(BaseModel):
    """Whether the process has started its service."""

    ready: bool


def health_json(h: Health) -> HealthResponse:
    """The JSON view of a Health message; raises pydantic.ValidationError if its sensors or info do not fit."""
    return HealthResponse(service=h.service, status=h.status, sensors=h.sensors, counters=h.counters,
                          config_version=h.config_version, detail=h.detail, info=h.info)


health_router = APIRouter(tags=["health"])


@health_router.get("/health", response_model=HealthResponse)
def get_health(request: Request, response: Response) -> HealthResponse:
    """This process's own health; the status code is 503 while the service is down."""
    service: Service = request.app.state.service
    h = health_json(service.health())
    if h.status == "down":
        response.status_code = 503
    return h


@health_router.get("/ready")
def ready(request: Request) -> Ready:
    """Whether this process has started its service."""
    return Ready(ready=getattr(request.app.state, "service", None) is not None)


class Liveness(BaseModel):
    """Whether the worker loop turns: what supervisors and container healthchecks restart on."""

    alive: bool
    stalled_s: float


#: ``/livez`` on every service process (the fuser's ``/health`` is the fleet's, so it cannot serve here).
liveness_router = APIRouter(tags=["health"])


@liveness_router.get("/livez", response_model=Liveness, responses={503: {"description": "worker stalled"}})
def livez(request: Request, response: Response) -> Liveness:
    """200 while the worker loop turns; 503 once it has not turned for ``watchdog_s`` (restart it)."""
    service: Service | None = getattr(request.app.state, "service", None)
    stalled = service.stalled_s() if service is not None else 0.0
    if stalled:
        response.status_code = 503
    return Liveness(alive=not stalled, stalled_s=round(stalled, 3))


ServiceFactory = Callable[[zenoh.Session], Service]


def create_app(factory: ServiceFactory, settings: ServiceSettings, title: str,
               routers: tuple[APIRouter, ...] = (), own_health: bool = True) -> FastAPI:
    """The service's FastAPI app; its lifespan opens the Zenoh session and runs the service.

    ``own_health=False`` leaves ``/health`` to one of ``routers`` (the fuser's fleet view).
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        session = open_session(settings.zenoh)
        service = factory(session)
        app.state.service = service
        service.start()
        log.info("%s running for robot %r", service.name, settings.robot)
        try:
            yield
        finally:
            service.stop()
            session.close()

    app = FastAPI(title=title, version="0.1.0", lifespan=lifespan)
    app.middleware("http")(_allow_header)
    http = getattr(settings, "http", None)  # every service's settings have one; the base model does not
    app.add_middleware(BodyLimit, max_bytes=(http if isinstance(http, HttpSettings) else HttpSettings(port=0))
                       .max_body_bytes)
    if own_health:
        app.include_router(health_router)
    app.include_router(liveness_router)
    for r in routers:
        app.include_router(r)
    return app


class BodyLimit:
    """ASGI middleware: a request whose body is larger than ``max_bytes`` gets 413 before any route, token
    check or parser sees it: at once by its Content-Length, or as soon as a body of unannounced length
    (chunked) passes the limit (such a body is gathered here, at most ``max_bytes``, then handed on)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers", [])).get(b"content-length")
        if length is not None:
            if not length.isdigit() or int(length) > self.max_bytes:
                await self._refuse(send)
                return
            await self.app(scope, receive, send)
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            msg = await receive()
            if msg["type"] != "http.request":  # the client went away
                return
            chunks.append(msg.get("body", b""))
            size += len(chunks[-1])
            if size > self.max_bytes:
                await self._refuse(send)
                return
            if not msg.get("more_body", False):
                break
        body, replayed = b"".join(chunks), False

        async def replay() -> Message:
            nonlocal replayed
            if replayed:
                return await receive()
            replayed = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)

    async def _refuse(self, send: Send) -> None:
        body = json.dumps({"detail": f"request body larger than {self.max_bytes} bytes"}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


async def _allow_header(request: Request, call_next: Callable[[Request], Awaitable[Response]]) -> Response:
    """A 405 lists every method of the path in ``Allow`` (Starlette lists only the first route's)."""
    response = await call_next(request)
    if response.status_code == 405:
        methods: set[str] = set()
        for route in _api_routes(request.app.router.routes):
            match, _ = route.matches({**request.scope, "method": "GET"})
            if match != Match.NONE:
                methods |= route.methods or set()
        response.headers["allow"] = ", ".join(sorted(methods))
    return response


def _api_routes(routes: Sequence[BaseRoute]) -> Iterator[APIRoute]:
    """Every APIRoute, also those of included routers (which newer FastAPI versions wrap)."""
    for route in routes:
        if isinstance(route, APIRoute):
            yield route
        inner = getattr(route, "original_router", None) or getattr(route, "router", None)
        if inner is not None and hasattr(inner, "routes"):
            yield from _api_routes(inner.routes)


LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def setup_logging(level: str = "info") -> None:
    """The one logging set-up of every entry point (services, tools, ``tta``): one format, a level name."""
    logging.basicConfig(level=level.upper(), format=LOG_FORMAT)
    logging.getLogger("httpx").setLevel(logging.WARNING)


def serve(app: FastAPI, settings: ServiceSettings, http: HttpSettings) -> None:
    """Run the app with uvicorn until SIGINT/SIGTERM, logging at ``settings.log_level``."""
    setup_logging(settings.log_level)
    uvicorn.run(app, host=http.host, port=http.port, log_level="warning", access_log=False)
