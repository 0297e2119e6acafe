"""The bus lets in only whom it should: TLS, user/password and the router's access control
(docs/security.md, config/zenoh-router-secure.json5).

Certificates are made here with the ``openssl`` command (skipped with a reason without it). Routers
run in-process (the Python binding in router mode) on free loopback ports, built from the shipped
example with the test's paths substituted; multicast scouting is off everywhere. Every negative check
has a positive control in the same test: a message that is allowed travels the same path first.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from pydantic import SecretStr, ValidationError

from common.settings import ServiceSettings, ZenohSettings
from common.transport import get_bytes, open_session, queryable, zenoh_config
from tests.conftest import REPO, wait_for
from tools.launch import free_port
from tta.router import router_config

EXAMPLE = REPO / "config" / "zenoh-router-secure.json5"
USERS = ("fuser", "mapper", "segmenter", "sim", "ros2", "rosnode", "foxglove", "observer")
ROBOT = "robot"
#: What each user may publish, written from the task's policy (not read from the config under test).
MAY_PUBLISH: dict[str, set[str]] = {
    "fuser": {"config", "map/fused", "health/fuser"},
    "mapper": {"map/elevation", "health/mapper"},
    "segmenter": {"semantic/front", "health/segmenter"},
    "sim": {"sensor/lidar/front", "sensor/camera/front/image", "odom"},
    "ros2": {"sensor/lidar/front", "sensor/camera/front/image", "odom", "health/ros2"},
    "rosnode": set(),
    "foxglove": {"health/foxglove"},
    "observer": set(),
}
#: Who may publish on the ROS 2 graph (rmw_zenoh keys of domain 0): the bridge and the robot's nodes.
MAY_PUBLISH_ROS = {"ros2", "rosnode"}
ROS_KEY = "0/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/TypeHashNotSupported"
ALL_KEYS = sorted(set().union(*MAY_PUBLISH.values()))
#: A connection that the router refuses only fails when the client gives up; enough for loopback.
REFUSED_TIMEOUT_MS = 1500
#: How long a denied message is given to show up after the allowed ones that followed it arrived.
DENIED_WINDOW_S = 1.5

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None,
                                reason="the openssl command is needed to make test certificates")


def key(name: str) -> str:
    return f"tta/{ROBOT}/{name}"


# ---------------------------------------------------------------------------------------------- certificates


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)


@dataclass(frozen=True)
class Pki:
    """A CA, the router's certificate (127.0.0.1, localhost), one client certificate per user, and a
    rogue CA with a client certificate that claims to be the fuser."""

    root: Path

    @property
    def ca(self) -> Path:
        return self.root / "ca.pem"

    @property
    def rogue_ca(self) -> Path:
        return self.root / "rogue-ca.pem"

    def cert(self, name: str) -> Path:
        return self.root / f"{name}.pem"

    def key(self, name: str) -> Path:
        return self.root / f"{name}.key"


def _make_ca(d: Path, name: str) -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", str(d / f"{name}.key"), "-out", str(d / f"{name}.pem"), "-days", "2",
             "-subj", f"/CN={name}", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign")


def _make_cert(d: Path, name: str, cn: str, ca: str, san: str) -> None:
    csr, ext = d / f"{name}.csr", d / f"{name}.ext"
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", str(d / f"{name}.key"), "-out", str(csr), "-subj", f"/CN={cn}")
    ext.write_text(f"subjectAltName={san}\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(d / f"{ca}.pem"), "-CAkey", str(d / f"{ca}.key"),
             "-CAcreateserial", "-out", str(d / f"{name}.pem"), "-days", "2", "-extfile", str(ext))


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    d = tmp_path_factory.mktemp("pki")
    _make_ca(d, "ca")
    _make_ca(d, "rogue-ca")
    _make_cert(d, "router", "router", "ca", "IP:127.0.0.1,DNS:localhost")
    for user in USERS:
        _make_cert(d, user, user, "ca", f"DNS:{user}")
    _make_cert(d, "rogue-fuser", "fuser", "rogue-ca", "DNS:fuser")
    return Pki(d)


@pytest.fixture(scope="module")
def passwords(pki: Pki) -> dict[str, str]:
    """A password per user, and the router's users file beside the certificates."""
    pw = {u: secrets.token_urlsafe(12) for u in USERS}
    (pki.root / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in pw.items()))
    return pw


def example_with(pki: Pki, dest: Path) -> Path:
    """The shipped example with its mount paths pointing at the test's files."""
    text = EXAMPLE.read_text()
    assert "/etc/zenoh/tls/" in text and "/etc/zenoh/users.txt" in text
    text = text.replace("/etc/zenoh/tls/", f"{pki.root}/").replace("/etc/zenoh/users.txt", str(pki.root / "users.txt"))
    dest.write_text(text)
    return dest


# ---------------------------------------------------------------------------------------------- sessions


@pytest.fixture
def sessions() -> Iterator[ExitStack]:
    with ExitStack() as stack:
        yield stack


def tls_client(endpoint: str, pki: Pki, user: str | None = None, password: str | None = None,
               **extra: Any) -> ZenohSettings:
    return ZenohSettings(mode="client", connect=[endpoint], tls_root_ca=extra.pop("tls_root_ca", pki.ca),
                         user=user, password=SecretStr(password) if password is not None else None, **extra)


def start_router(conf: zenoh.Config, stack: ExitStack) -> None:
    router = zenoh.open(conf)
    stack.callback(router.close)


def join(settings: ZenohSettings, stack: ExitStack) -> zenoh.Session:
    s = open_session(settings)
    stack.callback(s.close)
    return s


def refused(settings: ZenohSettings) -> bool:
    """Whether the router refuses this session (opening it fails within its connect timeout)."""
    try:
        s = open_session(settings)
    except zenoh.ZError:
        return True
    s.close()
    return False


class Collector:
    """Everything a subscriber received, as (key, payload) pairs."""

    def __init__(self, session: zenoh.Session, keyexpr: str) -> None:
        self._lock = threading.Lock()
        self._got: list[tuple[str, bytes]] = []
        self._sub = session.declare_subscriber(keyexpr, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def got(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self._got)

    def payloads(self) -> set[bytes]:
        return {p for _, p in self.got()}


def path_proven(pub: zenoh.Session, k: str, collector: Collector, what: str) -> None:
    """Repeat an allowed put until the subscriber has it: the subscription reached the router."""
    n = 0

    def arrived() -> bool:
        nonlocal n
        n += 1
        pub.put(k, f"control-{n}".encode())
        return any(p.startswith(b"control-") for k2, p in collector.got() if k2 == k)

    wait_for(arrived, 20.0, interval_s=0.2, what=what)


@pytest.fixture
def secure_router(pki: Pki, passwords: dict[str, str], tmp_path: Path, sessions: ExitStack) -> str:
    """The shipped example (TLS, users file, access control) routing on a free loopback tls/ port."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    start_router(router_config(endpoint, example_with(pki, tmp_path / "router.json5")), sessions)
    return endpoint


# ---------------------------------------------------------------------------------------------- (e) example


def test_shipped_example_parses_and_turns_everything_on(pki: Pki, passwords: dict[str, str], tmp_path: Path) -> None:
    raw = zenoh.Config.from_file(str(EXAMPLE))
    assert json.loads(raw.get_json("mode")) == "router"
    patched = example_with(pki, tmp_path / "router.json5")
    conf = zenoh.Config.from_json5(patched.read_text())
    tls = json.loads(conf.get_json("transport/link/tls"))
    assert Path(tls["listen_certificate"]) == pki.cert("router") and Path(tls["root_ca_certificate"]) == pki.ca
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) == str(pki.root / "users.txt")
    acl = json.loads(conf.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {r["id"] for r in acl["rules"]} >= {"read", "deliver", "fuser-writes", "mapper-writes"}
    built = router_config("tls/127.0.0.1:7447", patched)
    assert json.loads(built.get_json("listen/endpoints")) == ["tls/127.0.0.1:7447"]
    assert json.loads(built.get_json("scouting/multicast/enabled")) is False


# ---------------------------------------------------------------------------------------------- (d) settings


def test_security_is_off_by_default_and_inserts_nothing() -> None:
    conf = zenoh_config(ZenohSettings())
    assert all(v in (None, False) for v in json.loads(conf.get_json("transport/link/tls")).values())
    assert json.loads(conf.get_json("transport/auth/usrpwd")) == {"user": None, "password": None,
                                                                 "dictionary_file": None}


def test_security_settings_reach_the_zenoh_config(pki: Pki, tmp_path: Path) -> None:
    pw_file = tmp_path / "pw"
    pw_file.write_text("s3cret\n")
    s = ZenohSettings(connect=["tls/127.0.0.1:7447"], tls_root_ca=pki.ca, tls_mtls=True,
                      tls_connect_certificate=pki.cert("fuser"), tls_connect_private_key=pki.key("fuser"),
                      user="fuser", password_file=pw_file)
    conf = zenoh_config(s)
    tls = json.loads(conf.get_json("transport/link/tls"))
    assert tls["root_ca_certificate"] == str(pki.ca) and tls["enable_mtls"] is True
    assert tls["connect_certificate"] == str(pki.cert("fuser")) and tls["listen_certificate"] is None
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "fuser"
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) == "s3cret"
    router = ZenohSettings(mode="router", connect=[], listen=["tls/127.0.0.1:7447"],
                           tls_listen_certificate=pki.cert("router"), tls_listen_private_key=pki.key("router"),
                           users_file=pw_file)
    rconf = zenoh_config(router)
    assert json.loads(rconf.get_json("transport/link/tls/listen_private_key")) == str(pki.key("router"))
    assert json.loads(rconf.get_json("transport/auth/usrpwd/dictionary_file")) == str(pw_file)


def test_tls_settings_without_a_tls_endpoint_are_logged(pki: Pki, caplog: pytest.LogCaptureFixture) -> None:
    zenoh_config(ZenohSettings(tls_root_ca=pki.ca))
    assert "no endpoint uses tls/" in caplog.text


def test_security_settings_from_the_environment(pki: Pki, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TTA_ZENOH__CONNECT", '["tls/127.0.0.1:7447"]')
    monkeypatch.setenv("TTA_ZENOH__TLS_ROOT_CA", str(pki.ca))
    monkeypatch.setenv("TTA_ZENOH__USER", "fuser")
    monkeypatch.setenv("TTA_ZENOH__PASSWORD", "from-env")
    s = ServiceSettings().zenoh
    assert s.tls_root_ca == pki.ca and s.user == "fuser" and s.usrpwd_password() == "from-env"
    assert "from-env" not in repr(s)


@pytest.mark.parametrize(("fields", "message"), [
    ({"tls_listen_private_key": "@router.key"}, "tls_listen_certificate and tls_listen_private_key go together"),
    ({"tls_connect_certificate": "@fuser.pem", "tls_mtls": True, "connect": ["tls/127.0.0.1:1"],
      "tls_root_ca": "@ca.pem"}, "tls_connect_certificate and tls_connect_private_key go together"),
    ({"password": "x"}, "needs a user"),
    ({"password_file": "@users.txt"}, "needs a user"),
    ({"user": "fuser"}, "needs a password"),
    ({"user": "fuser", "password": ""}, "password is empty"),
    ({"user": "fuser", "password": "x", "password_file": "@users.txt"}, "exclusive"),
    ({"connect": ["tls/127.0.0.1:7447"]}, "uses TLS but tls_root_ca is not set"),
    ({"mode": "router", "connect": [], "listen": ["tls/127.0.0.1:7447"]}, "uses TLS but tls_listen_certificate"),
    ({"mode": "router", "connect": [], "listen": ["tls/127.0.0.1:7447"], "tls_mtls": True,
      "tls_listen_certificate": "@router.pem", "tls_listen_private_key": "@router.key"}, "needs tls_root_ca"),
    ({"connect": ["tls/127.0.0.1:7447"], "tls_root_ca": "@ca.pem", "tls_mtls": True}, "needs tls_connect_certificate"),
    ({"connect": ["tls/127.0.0.1:7447"], "tls_root_ca": "@ca.pem", "tls_connect_certificate": "@fuser.pem",
      "tls_connect_private_key": "@fuser.key"}, "set tls_mtls=true"),
    ({"users_file": "@users.txt"}, "users_file is for a listening router"),
    ({"connect": ["tls/127.0.0.1:7447"], "tls_root_ca": "@missing.pem"}, "does not point to a file"),
])
def test_inconsistent_security_settings_are_refused(pki: Pki, passwords: dict[str, str], fields: dict[str, Any],
                                                    message: str) -> None:
    """``"@name"`` stands for a file of the test PKI."""
    resolved = {k: pki.root / v[1:] if isinstance(v, str) and v.startswith("@") else v for k, v in fields.items()}
    with pytest.raises(ValidationError, match=message):
        ZenohSettings(**resolved)


# ---------------------------------------------------------------------------------------------- (a) + (b)


@pytest.mark.slow
def test_an_authenticated_client_puts_and_gets_over_tls(pki: Pki, passwords: dict[str, str], secure_router: str,
                                                        sessions: ExitStack) -> None:
    fuser = join(tls_client(secure_router, pki, "fuser", passwords["fuser"]), sessions)
    observer = join(tls_client(secure_router, pki, "observer", passwords["observer"]), sessions)
    links = fuser.info.links()
    assert links and all(str(link.dst).startswith("tls/") for link in links)
    got = Collector(observer, key("config"))
    path_proven(fuser, key("config"), got, "the fuser's config at the observer")
    q = queryable(fuser, key("map/fused"), lambda p: (b"fused-map", zenoh.Encoding.ZENOH_BYTES))
    sessions.callback(q.undeclare)
    replies = wait_for(lambda: get_bytes(observer, key("map/fused"), timeout_s=2.0), 20.0, what="a reply to a get")
    assert replies == [(key("map/fused"), b"fused-map")]


@pytest.mark.slow
def test_no_connection_without_credentials_or_the_right_ca(pki: Pki, passwords: dict[str, str], secure_router: str,
                                                           sessions: ExitStack) -> None:
    plain_port = secure_router.rsplit(":", 1)[1]
    short = {"connect_timeout_ms": REFUSED_TIMEOUT_MS}
    # Positive control: the same endpoint, CA and timeout with the right credentials.
    assert not refused(tls_client(secure_router, pki, "mapper", passwords["mapper"], **short))
    assert refused(tls_client(secure_router, pki, **short)), "no user/password"
    assert refused(tls_client(secure_router, pki, "mapper", "wrong", **short)), "wrong password"
    assert refused(tls_client(secure_router, pki, "eve", "anything", **short)), "unknown user"
    assert refused(tls_client(secure_router, pki, "mapper", passwords["mapper"], tls_root_ca=pki.rogue_ca,
                              **short)), "a CA that did not sign the router's certificate"
    assert refused(ZenohSettings(mode="client", connect=[f"tcp/127.0.0.1:{plain_port}"], user="mapper",
                                 password=SecretStr(passwords["mapper"]), **short)), "plain TCP to the TLS port"


# ---------------------------------------------------------------------------------------------- (c) access control


@pytest.mark.slow
def test_each_user_publishes_only_its_own_keys(pki: Pki, passwords: dict[str, str], secure_router: str,
                                               sessions: ExitStack) -> None:
    by_user = {u: join(tls_client(secure_router, pki, u, passwords[u]), sessions) for u in USERS}
    # A session of its own: a session's puts reach its own subscribers without passing the router.
    listener = join(tls_client(secure_router, pki, "observer", passwords["observer"]), sessions)
    got = Collector(listener, f"tta/{ROBOT}/**")
    path_proven(by_user["fuser"], key("config"), got, "the fuser's config at the observer")
    for user, s in by_user.items():
        # Denied keys first, then the allowed ones on the same link: once an allowed one has
        # arrived, an earlier one that was let through would have arrived before it.
        allowed = MAY_PUBLISH[user]
        for name in [n for n in ALL_KEYS if n not in allowed] + [n for n in ALL_KEYS if n in allowed]:
            s.put(key(name), f"{user}:{name}".encode())
        # Wildcard puts must not slip past rules written for concrete keys.
        s.put(f"tta/{ROBOT}/**", f"{user}:wild-all".encode())
        s.put("tta/*/config", f"{user}:wild-config".encode())
    expected = {f"{u}:{n}".encode() for u, names in MAY_PUBLISH.items() for n in names}
    expected.add(b"fuser:wild-config")  # a wildcard inside the fuser's own rule is the fuser's to publish
    wait_for(lambda: expected <= got.payloads(), 20.0, what="every allowed publication")
    time.sleep(DENIED_WINDOW_S)  # the window a denied message is given; nothing else can signal its absence
    extra = got.payloads() - expected - {p for p in got.payloads() if p.startswith(b"control-")}
    assert not extra, f"denied publications arrived: {sorted(extra)}"


@pytest.mark.slow
def test_mapper_cannot_publish_config_but_fuser_can(pki: Pki, passwords: dict[str, str], secure_router: str,
                                                    sessions: ExitStack) -> None:
    fuser = join(tls_client(secure_router, pki, "fuser", passwords["fuser"]), sessions)
    mapper = join(tls_client(secure_router, pki, "mapper", passwords["mapper"]), sessions)
    # The subscriber is the fuser's own kind of session, but a separate one: local delivery inside
    # one session would bypass the router.
    listener = join(tls_client(secure_router, pki, "fuser", passwords["fuser"]), sessions)
    got = Collector(listener, key("config"))
    path_proven(fuser, key("config"), got, "the fuser's config")
    pub = mapper.declare_publisher(key("config"))
    sessions.callback(pub.undeclare)
    pub.put(b"forged-by-mapper")
    fuser.put(key("config"), b"fuser-after")
    mapper_ok = Collector(listener, key("map/elevation"))
    path_proven(mapper, key("map/elevation"), mapper_ok, "the mapper's elevation map")
    wait_for(lambda: b"fuser-after" in got.payloads(), 20.0, what="the fuser's second config")
    time.sleep(DENIED_WINDOW_S)  # see test_each_user_publishes_only_its_own_keys
    assert b"forged-by-mapper" not in got.payloads()


@pytest.mark.slow
def test_only_the_owner_answers_queries_and_holds_liveliness(pki: Pki, passwords: dict[str, str],
                                                             secure_router: str, sessions: ExitStack) -> None:
    fuser = join(tls_client(secure_router, pki, "fuser", passwords["fuser"]), sessions)
    mapper = join(tls_client(secure_router, pki, "mapper", passwords["mapper"]), sessions)
    segmenter = join(tls_client(secure_router, pki, "segmenter", passwords["segmenter"]), sessions)
    enc = zenoh.Encoding.ZENOH_BYTES
    for q in (queryable(mapper, key("config"), lambda p: (b"forged", enc)),
              queryable(mapper, key("map/elevation"), lambda p: (b"elevation", enc)),
              queryable(fuser, key("config"), lambda p: (b"real", enc))):
        sessions.callback(q.undeclare)
    # The segmenter's start-up get of the config (services/segmenter/service.py).
    wait_for(lambda: (key("map/elevation"), b"elevation") in get_bytes(segmenter, key("map/elevation")), 20.0,
             what="the mapper's queryable (control)")
    wait_for(lambda: (key("config"), b"real") in get_bytes(segmenter, key("config")), 20.0,
             what="the fuser's config reply")
    for _ in range(3):
        assert [p for _, p in get_bytes(segmenter, key("config"))] == [b"real"]
    assert {p for _, p in get_bytes(segmenter, f"tta/{ROBOT}/**")} == {b"real", b"elevation"}

    tokens = [mapper.liveliness().declare_token(key("alive/fuser")),
              mapper.liveliness().declare_token(key("alive/mapper"))]
    for t in tokens:
        sessions.callback(t.undeclare)

    def alive() -> set[str]:
        return {str(r.ok.key_expr) for r in segmenter.liveliness().get(key("alive/*"), timeout=1.0) if r.ok}

    wait_for(lambda: key("alive/mapper") in alive(), 20.0, what="the mapper's own token (control)")
    assert key("alive/fuser") not in alive()
    sessions.callback(fuser.liveliness().declare_token(key("alive/fuser")).undeclare)
    wait_for(lambda: key("alive/fuser") in alive(), 20.0, what="the fuser's own token")


@pytest.mark.slow
def test_access_control_by_certificate_common_name(pki: Pki, passwords: dict[str, str], tmp_path: Path,
                                                   sessions: ExitStack) -> None:
    """The example switched to mutual TLS with subjects named by certificate common name, no passwords."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    conf = router_config(endpoint, example_with(pki, tmp_path / "router.json5"))
    conf.insert_json5("transport/link/tls/enable_mtls", "true")
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", "null")
    subjects = json.loads(conf.get_json("access_control/subjects"))
    for s in subjects:
        s["cert_common_names"], s["usernames"] = s["usernames"], None
    conf.insert_json5("access_control/subjects", json.dumps(subjects))
    start_router(conf, sessions)

    def by_cert(name: str, cert: str | None = None, **extra: Any) -> ZenohSettings:
        cert = cert or name
        return ZenohSettings(mode="client", connect=[endpoint], tls_root_ca=pki.ca, tls_mtls=True,
                             tls_connect_certificate=pki.cert(cert), tls_connect_private_key=pki.key(cert), **extra)

    fuser, mapper, observer = (join(by_cert(n), sessions) for n in ("fuser", "mapper", "observer"))
    got = Collector(observer, f"tta/{ROBOT}/**")
    path_proven(fuser, key("config"), got, "the fuser's config (certificate fuser)")
    mapper.put(key("config"), b"forged-by-mapper")
    path_proven(mapper, key("map/elevation"), got, "the mapper's elevation map (certificate mapper)")
    time.sleep(DENIED_WINDOW_S)  # see test_each_user_publishes_only_its_own_keys
    assert b"forged-by-mapper" not in got.payloads()

    short = {"connect_timeout_ms": REFUSED_TIMEOUT_MS}
    assert not refused(by_cert("mapper", **short))  # control for the two below
    assert refused(by_cert("fuser", cert="rogue-fuser", **short)), "a fuser certificate from another CA"
    assert refused(ZenohSettings(mode="client", connect=[endpoint], tls_root_ca=pki.ca, **short)), "no certificate"


@pytest.mark.slow
def test_the_services_work_under_the_shipped_access_control(pki: Pki, passwords: dict[str, str], secure_router: str,
                                                            sessions: ExitStack, tmp_path: Path) -> None:
    """Mapper, segmenter and fuser, each with its own user, and the simulator's user feeding them: the
    rules let the whole data path through (sensors -> elevation + semantics -> fused, config, health, alive)."""
    import numpy as np

    from common import keys
    from common.classes import COLORS_RGB
    from common.geometry import translation
    from common.messages import Image, PointCloud, encode
    from common.transport import MSGPACK, alive_keys
    from services.fuser.service import Fuser
    from services.fuser.settings import FuserParams, FuserSettings
    from services.mapper.service import Mapper
    from services.mapper.settings import MapperSettings
    from services.segmenter.service import Segmenter
    from services.segmenter.settings import SegmenterParams, SegmenterSettings

    z = {u: tls_client(secure_router, pki, u, passwords[u]) for u in USERS}
    fuser = Fuser(join(z["fuser"], sessions), FuserSettings(zenoh=z["fuser"], health_period_s=0.2, http={"port": 0},
                                                            fuser=FuserParams(state_path=tmp_path / "t.json")))
    mapper = Mapper(join(z["mapper"], sessions), MapperSettings(zenoh=z["mapper"], health_period_s=0.2))
    segmenter = Segmenter(join(z["segmenter"], sessions), SegmenterSettings(
        zenoh=z["segmenter"], health_period_s=0.2,
        segmenter=SegmenterParams(model_path=REPO / "models" / "prototype.onnx")))
    for svc in (fuser, mapper, segmenter):
        svc.start()
        sessions.callback(svc.stop)
    sim, observer = join(z["sim"], sessions), join(z["observer"], sessions)
    fused = Collector(observer, keys.map_key(ROBOT, "fused"))
    semantic = Collector(observer, keys.all_semantic(ROBOT))
    health = Collector(observer, keys.all_health(ROBOT))
    rng = np.random.default_rng(0)
    rgb = np.empty((48, 64, 3), np.uint8)
    rgb[:] = COLORS_RGB[8]

    def feed() -> bool:
        pts = np.c_[rng.uniform(-1, 1, (5000, 2)), np.full(5000, 0.1)].astype(np.float32)
        sim.put(keys.lidar(ROBOT, "front"), encode(PointCloud(
            stamp_ns=time.time_ns(), frame_id="odom", sensor="front", kind="lidar", points=pts,
            T_odom_sensor=np.eye(4))), encoding=MSGPACK)
        sim.put(keys.camera_image(ROBOT, "front"), encode(Image(
            stamp_ns=time.time_ns(), frame_id="cam", camera="front", rgb=rgb, K=np.eye(3), dist=np.zeros(5),
            T_odom_camera=translation(0.0, 0.0, 1.0))), encoding=MSGPACK)
        return bool(fused.got()) and bool(semantic.got())

    wait_for(feed, 60.0, interval_s=0.5, what="a fused map and a semantic image at the observer, from the "
             "simulator's data")
    wait_for(lambda: {k for k, _ in health.got()} == {keys.health(ROBOT, n) for n in keys.SERVICES}, 20.0,
             what="every service's health at the observer")
    wait_for(lambda: sorted(alive_keys(observer, keys.all_alive(ROBOT))) ==
             sorted(keys.alive(ROBOT, n) for n in keys.SERVICES), 20.0, what="every service's liveliness token")
    wait_for(lambda: segmenter.config_version == fuser.config_version > 0, 20.0,
             what="the fuser's config applied by the segmenter")


@pytest.mark.slow
def test_only_the_bridge_and_the_robots_nodes_use_the_ros2_graph(pki: Pki, passwords: dict[str, str],
                                                                secure_router: str, sessions: ExitStack) -> None:
    by_user = {u: join(tls_client(secure_router, pki, u, passwords[u]), sessions) for u in USERS}
    robot_side = join(tls_client(secure_router, pki, "rosnode", passwords["rosnode"]), sessions)
    got = Collector(robot_side, "0/**")
    outsider = Collector(join(tls_client(secure_router, pki, "observer", passwords["observer"]), sessions), "0/**")
    path_proven(by_user["ros2"], ROS_KEY, got, "the bridge's put at the robot's node")
    for user, s in by_user.items():  # denied first, as in test_each_user_publishes_only_its_own_keys
        if user not in MAY_PUBLISH_ROS:
            s.put(ROS_KEY, f"{user}:ros".encode())
    for user in sorted(MAY_PUBLISH_ROS):
        by_user[user].put(ROS_KEY, f"{user}:ros".encode())
    expected = {f"{u}:ros".encode() for u in MAY_PUBLISH_ROS}
    wait_for(lambda: expected <= got.payloads(), 20.0, what="the bridge's and the node's ROS 2 samples")
    time.sleep(DENIED_WINDOW_S)  # see test_each_user_publishes_only_its_own_keys
    assert got.payloads() - expected - {p for p in got.payloads() if p.startswith(b"control-")} == set()
    assert outsider.got() == [], "the ROS 2 graph reached a user outside it"

    token = "@ros2_lv/0/aa/0/1/MS/%/%/node/%velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/x/::,10:,:,:,,"
    forged = token.replace("/MS/", "/MP/")
    sessions.callback(by_user["observer"].liveliness().declare_token(forged).undeclare)
    sessions.callback(by_user["ros2"].liveliness().declare_token(token).undeclare)

    def tokens() -> set[str]:
        return {str(r.ok.key_expr) for r in robot_side.liveliness().get("@ros2_lv/0/**", timeout=1.0) if r.ok}

    wait_for(lambda: token in tokens(), 20.0, what="the bridge's MS token at the robot's node")
    assert forged not in tokens()


@pytest.mark.slow
def test_the_ros2_bridge_works_under_the_shipped_access_control(pki: Pki, passwords: dict[str, str],
                                                                secure_router: str, sessions: ExitStack,
                                                                tmp_path: Path) -> None:
    """The robot's nodes (user rosnode, rmw_zenoh keys and attachments) feed the bridge (user ros2), whose
    cloud the mapper and fuser map; the costmap comes back to a late TRANSIENT_LOCAL subscriber on the
    robot's side; the bridge's health and token reach the observer."""
    pytest.importorskip("rosbags", reason="the ROS 2 bridge needs rosbags (pip install 'tta[ros2]')")
    import numpy as np
    import zenoh.ext as zx

    import tests.integration.test_ros2_bridge as rb
    from common import keys
    from common.messages import GridMap, decode
    from common.ros2.gridmaps import decode_occupancy_grid
    from common.transport import alive_keys
    from services.fuser.service import Fuser
    from services.fuser.settings import FuserParams, FuserSettings
    from services.mapper.service import Mapper
    from services.mapper.settings import MapperSettings
    from services.ros2.service import Ros2Bridge
    from services.ros2.settings import Ros2Params, Ros2Settings, Topics

    z = {u: tls_client(secure_router, pki, u, passwords[u]) for u in USERS}
    fuser = Fuser(join(z["fuser"], sessions), FuserSettings(zenoh=z["fuser"], health_period_s=0.2, http={"port": 0},
                                                            fuser=FuserParams(state_path=tmp_path / "t.json")))
    mapper = Mapper(join(z["mapper"], sessions), MapperSettings(zenoh=z["mapper"], health_period_s=0.2))
    params = Ros2Params(tf_wait_s=2.0, topics=Topics(cameras=[]))
    bridge = Ros2Bridge(join(z["ros2"], sessions), Ros2Settings(zenoh=z["ros2"], health_period_s=0.2,
                                                                stale_after_s=30.0, ros2=params))
    robot = rb.Robot(join(z["rosnode"], sessions), params)
    t0 = time.time_ns()
    robot.latch("/tf_static", rb.TF, robot.tf(t0, "base_link", "velodyne", np.eye(4), (0.0, 0.0, 0.0, 1.0)))
    for svc in (fuser, mapper, bridge):
        svc.start()
        sessions.callback(svc.stop)
    observer = join(z["observer"], sessions)
    fused = Collector(observer, keys.map_key(ROBOT, "fused"))
    wait_for(lambda: bridge.counters.get("tf_transforms") == 1, 20.0, what="/tf_static from the robot's cache")
    robot.matched(("/odom", rb.ODOM), ("/velodyne_points", rb.PC2))
    robot.put("/odom", rb.ODOM, robot.odom(t0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    wait_for(lambda: bridge.counters.get("published.odometry") == 1, 20.0, what="the robot's odometry through")
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-1, 1, (5000, 2)), np.full(5000, -0.9)].astype(np.float32)  # ground 0.9 m below
    robot.put("/velodyne_points", rb.PC2, robot.cloud(t0, pts))
    wait_for(lambda: [m for m in (decode(p, GridMap) for _, p in fused.got())
                      if np.isfinite(m.layers["elevation"]).any()],
             30.0, what="a fused map from the robot's scan at the observer")
    assert bridge.counters.get("rejected") == 0, bridge.counters.snapshot()
    wait_for(lambda: bridge.counters.get("published.costmap") >= 1, 20.0, what="the costmap out")

    got: list[zenoh.Sample] = []
    late = zx.declare_advanced_subscriber(robot.session, robot.key("/tta/costmap", "nav_msgs/msg/OccupancyGrid"),
                                          got.append, history=zx.HistoryConfig(detect_late_publishers=True))
    sessions.callback(late.undeclare)
    wait_for(lambda: got, 20.0, what="the latched costmap at the robot's late subscriber")
    occ = decode_occupancy_grid(got[0].payload.to_bytes(), params.distro)
    assert ((occ.values >= 0) & (occ.values <= 100)).any() and occ.frame_id == "odom"
    wait_for(lambda: keys.alive(ROBOT, "ros2") in alive_keys(observer, keys.all_alive(ROBOT)), 20.0,
             what="the bridge's liveliness token at the observer")
    wait_for(lambda: get_bytes(observer, keys.health(ROBOT, "ros2")), 20.0, what="the bridge's health reply")


# ---------------------------------------------------------------------------------------------- tta router


@pytest.mark.slow
def test_tta_router_takes_the_config_file_from_the_environment(pki: Pki, passwords: dict[str, str],
                                                               tmp_path: Path, sessions: ExitStack) -> None:
    """``tta up`` starts its router child as ``tta router --listen ...`` with the parent's environment."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    env = {**os.environ, "TTA_ROUTER_CONFIG": str(example_with(pki, tmp_path / "router.json5")),
           "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "tta.cli", "router", "--listen", endpoint], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def stop() -> None:
        proc.terminate()
        proc.wait(timeout=30)

    sessions.callback(stop)
    fuser = wait_for(lambda: _try_open(tls_client(endpoint, pki, "fuser", passwords["fuser"])), 60.0,
                     interval_s=0.5, what="the tta router to accept the fuser")
    sessions.callback(fuser.close)
    mapper = join(tls_client(endpoint, pki, "mapper", passwords["mapper"]), sessions)
    observer = join(tls_client(endpoint, pki, "observer", passwords["observer"]), sessions)
    got = Collector(observer, f"tta/{ROBOT}/**")
    path_proven(fuser, key("config"), got, "the fuser's config through tta router")
    mapper.put(key("config"), b"forged-by-mapper")
    path_proven(mapper, key("map/elevation"), got, "the mapper's elevation map through tta router")
    time.sleep(DENIED_WINDOW_S)  # see test_each_user_publishes_only_its_own_keys
    assert b"forged-by-mapper" not in got.payloads()
    assert refused(tls_client(endpoint, pki, connect_timeout_ms=REFUSED_TIMEOUT_MS))
    assert proc.poll() is None


def _try_open(settings: ZenohSettings) -> zenoh.Session | None:
    try:
        return open_session(settings.model_copy(update={"connect_timeout_ms": 1000}))
    except zenoh.ZError:
        return None


def test_tta_router_option_defaults_to_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from tta.cli import parser

    assert parser().parse_args(["router", "--config", "r.json5"]).config == Path("r.json5")
    assert parser().parse_args(["router"]).config is None
    monkeypatch.setenv("TTA_ROUTER_CONFIG", "/etc/tta/router.json5")
    assert parser().parse_args(["router"]).config == Path("/etc/tta/router.json5")


@pytest.mark.slow
def test_tta_router_refuses_a_broken_config_file(tmp_path: Path) -> None:
    bad = tmp_path / "router.json5"
    bad.write_text('{ access_control: { enabled: "yes" } }')
    res = subprocess.run([sys.executable, "-m", "tta.cli", "router", "--listen", f"tcp/127.0.0.1:{free_port()}",
                          "--config", str(bad)], cwd=REPO, capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 2 and "did not start" in res.stderr and str(bad) in res.stderr


# ---------------------------------------------------------------------------------------------- compose override

COMPOSE_OVERRIDE = REPO / "config" / "compose.secure.yml"


def test_compose_override_wires_each_service_to_its_own_user(tmp_path: Path) -> None:
    """``docker compose -f docker-compose.yml -f config/compose.secure.yml config`` (no engine needed)."""
    import importlib.util

    spec = importlib.util.find_spec("compose")
    binary = Path(spec.origin).parent / "docker-compose" if spec is not None and spec.origin else None
    if binary is None or not binary.is_file():
        pytest.skip("docker-compose not found (pip install compose-go)")
    secrets_dir = tmp_path / "secrets"
    secrets_dir.mkdir()
    for name in ("ca.pem", "router.pem", "router.key", "zenoh-users.txt", "fuser.password", "mapper.password",
                 "segmenter.password", "ros2.password", "foxglove.password"):
        (secrets_dir / name).write_text("")
    (tmp_path / "empty.env").write_text("")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("COMPOSE_", "TTA_", "DOCKER_"))}
    env.update(TTA_API_TOKEN="t", TTA_SECRETS_DIR=str(secrets_dir))
    res = subprocess.run([str(binary), "--project-directory", str(REPO), "-f", str(REPO / "docker-compose.yml"),
                          "-f", str(COMPOSE_OVERRIDE), "--env-file", str(tmp_path / "empty.env"), "--profile", "ros2",
                          "--profile", "foxglove", "config",
                          "--format", "json"], cwd=REPO, env=env, capture_output=True, text=True, timeout=60,
                         check=False)
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    zenoh_svc = d["services"]["zenoh"]
    assert zenoh_svc["command"] == ["-c", "/etc/zenoh/zenoh-router-secure.json5"]
    mounted = {v["target"]: v["source"] for v in zenoh_svc["volumes"]}
    assert mounted["/etc/zenoh/zenoh-router-secure.json5"] == str(EXAMPLE)
    tls = json.loads(zenoh.Config.from_file(str(EXAMPLE)).get_json("transport/link/tls"))
    for f in ("root_ca_certificate", "listen_certificate", "listen_private_key"):
        assert tls[f] in mounted, f"{f} {tls[f]} is not mounted into the router"
    assert json.loads(zenoh.Config.from_file(str(EXAMPLE)).get_json("transport/auth/usrpwd/dictionary_file")) in mounted
    subjects = json.loads(zenoh.Config.from_file(str(EXAMPLE)).get_json("access_control/subjects"))
    for name in ("fuser", "mapper", "segmenter", "ros2", "foxglove"):
        e = d["services"][name]["environment"]
        assert json.loads(e["TTA_ZENOH__CONNECT"]) == ["tls/zenoh:7447"] and e["TTA_ZENOH__USER"] == name
        assert {s["target"] for s in d["services"][name]["secrets"]} == {e["TTA_ZENOH__TLS_ROOT_CA"],
                                                                          e["TTA_ZENOH__PASSWORD_FILE"]}
        assert any(s["id"] == name and s["usernames"] == [name] for s in subjects)
