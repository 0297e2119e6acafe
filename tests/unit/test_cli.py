"""``tta up``'s children: their commands, environments and liveliness URLs."""

from __future__ import annotations

from pathlib import Path

from tta.cli import build_children, parser


def children(*args: str) -> dict[str, object]:
    a = parser().parse_args(["up", "--api", "127.0.0.1:9000", "--state-dir", "/tmp/x", *args])
    return {c.name: c for c in build_children(a, "tok")}


def test_each_service_is_watched_on_its_own_port() -> None:
    c = children()
    assert set(c) == {"router", "fuser", "mapper", "segmenter", "sim"}
    assert [c[n].live_url for n in ("fuser", "mapper", "segmenter")] == [  # type: ignore[attr-defined]
        "http://127.0.0.1:9000/livez", "http://127.0.0.1:9001/livez", "http://127.0.0.1:9002/livez"]
    assert c["router"].live_url is None and c["sim"].live_url is None  # type: ignore[attr-defined]
    assert c["fuser"].env["TTA_API_TOKEN"] == "tok" and "TTA_API_TOKEN" not in c["mapper"].env  # type: ignore[attr-defined]


def test_with_credentials_each_child_joins_as_its_own_user(tmp_path: Path) -> None:
    c = children("--zenoh-credentials", str(tmp_path))
    for name in ("fuser", "mapper", "segmenter", "sim"):
        env = c[name].env  # type: ignore[attr-defined]
        assert env["TTA_ZENOH__USER"] == name
        assert env["TTA_ZENOH__PASSWORD_FILE"] == str(tmp_path.resolve() / f"{name}.password")
    assert "TTA_ZENOH__USER" not in c["router"].env  # type: ignore[attr-defined]
    assert "TTA_ZENOH__USER" not in children()["mapper"].env  # type: ignore[attr-defined]
