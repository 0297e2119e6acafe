"""The fuser's tunables as Foxglove parameters: one parameter per leaf of the tree, named by its path
(``fusion.mode``, ``traversability.slope_critical_deg``, ``class_scores.mud``).

The values shown are the latest ``Config`` on ``tta/<robot>/config``. Read-only unless the bridge has the
fuser's REST token: then a set request becomes one ``PATCH /config`` of exactly the parameters in it, so the
fuser validates it as it validates any REST change; whatever it refuses changes nothing and its message is
shown to the client as a server status message.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping
from typing import Any

import httpx
from foxglove import Parameter, ParameterType

from services.runtime import Counters

log = logging.getLogger(__name__)
Leaf = bool | int | float | str
#: The status id of parameter refusals: a client shows the latest one.
STATUS_ID = "tta-parameters"


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Leaf]:
    """``{"fusion": {"mode": "min"}}`` -> ``{"fusion.mode": "min"}`` (leaves in tree order)."""
    out: dict[str, Leaf] = {}
    for k, v in tree.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, name + "."))
        else:
            out[name] = v
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`flatten`: a nested partial tree (a ``PATCH /config`` body)."""
    out: dict[str, Any] = {}
    for name, v in flat.items():
        *parents, leaf = name.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


def to_parameter(name: str, value: Leaf) -> Parameter:
    """A Foxglove parameter; floats carry the float64 type hint so that 30.0 stays a float."""
    if isinstance(value, float):
        return Parameter(name, value=value, type=ParameterType.Float64)
    return Parameter(name, value=value)


def fuser_message(r: httpx.Response) -> str:
    """The fuser's own words for a refused PATCH: each ``loc: msg`` of a 422, or its ``detail`` string."""
    try:
        detail = r.json().get("detail")
    except ValueError:
        return f"HTTP {r.status_code}: {r.text[:200]}"
    if isinstance(detail, list):
        parts = []
        for e in detail:
            loc = [str(x) for x in e.get("loc", []) if x != "body"]
            parts.append(f"{'.'.join(loc)}: {e.get('msg', '')}" if loc else str(e.get("msg", "")))
        return "; ".join(parts)
    return str(detail)


class Refused(Exception):
    """A set request that changes nothing: ``kind`` for counting, the message for the client."""

    def __init__(self, kind: str, message: str) -> None:
        self.kind = kind
        super().__init__(message)


class TunableParameters:
    """The current tunables (from the config key) and the set path to the fuser.

    :param status: shows a message to the clients (the server's status message).
    """

    def __init__(self, counters: Counters, fuser_url: str, token: str | None, timeout_s: float,
                 status: Callable[[str, bool], None]) -> None:
        self.counters = counters
        self.url = fuser_url.rstrip("/") + "/config"
        self.token = token
        self.timeout_s = timeout_s
        self._status = status
        self._lock = threading.Lock()
        self.version = 0
        self._values: dict[str, Leaf] = {}

    @property
    def writable(self) -> bool:
        return self.token is not None

    def update(self, version: int, body: Mapping[str, Any]) -> list[Parameter]:
        """Take a config (unless it is older than the one held); returns the parameters that changed."""
        flat = flatten(body)
        with self._lock:
            if version < self.version:
                return []
            changed = [n for n, v in flat.items() if n not in self._values or self._values[n] != v
                       or type(self._values[n]) is not type(v)]
            self.version, self._values = version, flat
        return [to_parameter(n, flat[n]) for n in changed]

    def get(self, names: list[str]) -> list[Parameter]:
        """The named parameters that exist (all of them for an empty list)."""
        with self._lock:
            values = dict(self._values)
        return [to_parameter(n, v) for n, v in values.items() if not names or n in names]

    def set(self, params: list[Parameter]) -> list[Parameter]:
        """Apply a set request through the fuser, or refuse all of it; returns the parameters' values after."""
        names = [p.name for p in params]
        self.counters.inc("params.set_requests")
        try:
            version, body = self._apply(params)
        except Refused as e:
            self.counters.inc("params.refused")
            self.counters.inc(f"params.refused.{e.kind}")
            log.warning("parameter set %s refused (%s): %s", names, e.kind, e)
            self._status(f"parameters {', '.join(names)} not set: {e}", True)
            return self.get(names)
        self.update(version, body)
        self.counters.inc("params.applied")
        self._status(f"parameters {', '.join(names)} set: config version {version}", False)
        return self.get(names)

    def _apply(self, params: list[Parameter]) -> tuple[int, dict[str, Any]]:
        if self.token is None:
            raise Refused("read_only", "the bridge is read-only (it has no REST token, TTA_FOXGLOVE__REST_TOKEN)")
        with self._lock:
            known = set(self._values)
        if not known:
            raise Refused("no_config", "no config from the fuser yet")
        unknown = sorted(p.name for p in params if p.name not in known)
        if unknown:
            raise Refused("unknown", f"unknown parameter(s) {unknown}")
        values: dict[str, Any] = {}
        for p in params:
            v = p.get_value()
            if v is None or isinstance(v, bytes | list | dict):
                raise Refused("type", f"{p.name}: a number, boolean or string is expected, got {v!r}")
            values[p.name] = v
        try:
            r = httpx.patch(self.url, json=unflatten(values), timeout=self.timeout_s,
                            headers={"Authorization": f"Bearer {self.token}"})
        except httpx.HTTPError as e:
            raise Refused("unreachable", f"the fuser at {self.url} did not answer: {e}") from None
        if r.status_code != 200:
            raise Refused("invalid" if r.status_code == 422 else f"http_{r.status_code}", fuser_message(r))
        data = r.json()
        return int(data["version"]), dict(data["body"])
