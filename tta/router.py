"""A Zenoh router in one process (the Python binding in router mode), for machines without zenohd.

Without a config file it routes on one endpoint with multicast scouting off. With one (``--config``,
or ``TTA_ROUTER_CONFIG`` for ``tta up``'s router child) the file supplies everything else — TLS,
user/password, access control — and the router still listens where ``--listen`` says.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
from pathlib import Path

import zenoh

from common.errors import ConfigError
from common.settings import ZenohSettings
from common.transport import zenoh_config

log = logging.getLogger(__name__)


def router_config(listen: str, config_file: Path | None = None) -> zenoh.Config:
    """The router's zenoh.Config: from ``config_file`` when given, with mode router, ``listen`` as the one
    listen endpoint and multicast scouting off; raises ConfigError when the file does not parse."""
    if config_file is None:
        return zenoh_config(ZenohSettings(mode="router", listen=[listen], connect=[]))
    try:
        conf = zenoh.Config.from_file(str(config_file))
    except (zenoh.ZError, OSError) as e:
        raise ConfigError(f"router config {config_file}: {e}") from e
    in_file = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(in_file, list) and in_file and in_file != [listen]:
        log.info("router config %s listens on %s; --listen %s replaces it", config_file, in_file, listen)
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    # The project's rule: no multicast unless asked for, and the router has no setting to ask with.
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def describe(conf: zenoh.Config) -> str:
    """What a router config turns on, for the log (no secrets): TLS, mTLS, user/password, access control."""
    tls = json.loads(conf.get_json("transport/link/tls"))
    usrpwd = json.loads(conf.get_json("transport/auth/usrpwd"))
    acl = json.loads(conf.get_json("access_control"))
    parts = [
        "tls" if tls.get("listen_certificate") else "no tls",
        "mtls" if tls.get("enable_mtls") else "no mtls",
        "usrpwd" if usrpwd.get("dictionary_file") else "no usrpwd",
        f"access control (default {acl.get('default_permission')})" if acl.get("enabled") else "no access control",
    ]
    return ", ".join(parts)


def run_router(listen: str, stop: threading.Event, config_file: Path | None = None) -> None:
    """Route on ``listen`` until ``stop`` is set; ``config_file`` as in :func:`router_config`."""
    conf = router_config(listen, config_file)
    session = zenoh.open(conf)
    log.info("zenoh router listening on %s (%s)", listen, describe(conf))
    try:
        stop.wait()
    finally:
        session.close()


def main(listen: str, config_file: Path | None = None) -> None:
    """``tta router``: route until SIGINT or SIGTERM."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        run_router(listen, stop, config_file)
    except (ConfigError, zenoh.ZError) as e:
        log.error("the zenoh router did not start: %s", e)
        raise SystemExit(2) from e
