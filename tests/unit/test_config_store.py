"""The fuser's tunables store: durable writes, recovery from bad state files, persist-before-apply."""

from __future__ import annotations

import errno
import json
import os
import threading
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from common.errors import ConfigError, StateWriteError
from common.settings import Tunables, apply_patch
from services.fuser.config_store import ConfigStore

STEP = {"traversability": {"step_critical_m": 0.1}}


def state(version: int, body: Tunables | None = None) -> bytes:
    return json.dumps({"version": version, "body": (body or Tunables()).model_dump()}, indent=2).encode()


def stored(path: Path) -> dict[str, Any]:
    loaded: dict[str, Any] = json.loads(path.read_bytes())
    return loaded


@pytest.fixture
def path(tmp_path: Path) -> Path:
    return tmp_path / "tunables.json"


def test_round_trip_keeps_the_previous_state_as_bak(path: Path) -> None:
    ConfigStore(path).patch(STEP)
    again = ConfigStore(path)
    t, v = again.current()
    assert v == 2 and t.traversability.step_critical_m == 0.1 and again.recovered is None
    again.patch({"fusion": {"mode": "min"}})
    assert stored(path)["version"] == 3
    bak = stored(path.with_name("tunables.json.bak"))
    assert bak["version"] == 2 and bak["body"] == t.model_dump()


def test_writes_fsync_the_file_then_the_directory(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    store = ConfigStore(path)
    store.patch(STEP)  # a state file exists from here on, so the next patch also writes the .bak
    synced: list[tuple[str, int | None]] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        target = os.readlink(f"/proc/self/fd/{fd}")
        # what the state file holds when its directory is synced: the rename must come first
        synced.append((target, stored(path)["version"] if os.path.isdir(target) else None))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    store.patch({"fusion": {"mode": "min"}})
    directory = str(path.parent)
    assert (str(path) + ".bak.tmp", None) in synced
    assert (str(path) + ".tmp", None) in synced
    assert synced[-1] == (directory, 3)
    assert [t for t, _ in synced].index(str(path) + ".bak.tmp") < [t for t, _ in synced].index(str(path) + ".tmp")
    assert stored(path.with_name("tunables.json.bak"))["version"] == 2
    assert not path.with_name("tunables.json.tmp").exists()


FULL = state(4, apply_patch(Tunables(), STEP))


@pytest.mark.parametrize(("bad", "reason"), [
    (b"", "empty"),
    (FULL[: len(FULL) // 2], "not JSON"),  # a torn write
    (b"{not json at all", "not JSON"),
    (b"[1, 2, 3]", "list"),
    (json.dumps({"body": Tunables().model_dump()}).encode(), "version"),
    (json.dumps({"version": 3, "body": {"traversability": {"weights": {"slope": 5.0}}}}).encode(),
     "does not validate"),
], ids=["empty", "truncated", "bad-json", "json-list", "no-version", "invalid-body"])
def test_a_corrupt_state_file_is_moved_aside_and_the_store_starts(
        path: Path, bad: bytes, reason: str, caplog: pytest.LogCaptureFixture) -> None:
    path.write_bytes(bad)
    store = ConfigStore(path)
    t, v = store.current()
    assert t == Tunables()
    assert v == (4 if reason == "does not validate" else 1)  # the invalid body's version 3 is readable
    assert path.with_name("tunables.json.corrupt").read_bytes() == bad
    assert store.recovered is not None and str(path) in store.recovered and reason in store.recovered
    assert "\n" not in store.recovered
    assert [r.levelname for r in caplog.records if r.name == "services.fuser.config_store"] == ["WARNING"]
    # the recovered state is written back, so a restart before the next PATCH does not fall back further
    again = ConfigStore(path)
    assert again.current() == (t, v) and again.recovered is None


def test_an_older_corrupt_file_is_replaced(path: Path) -> None:
    path.with_name("tunables.json.corrupt").write_bytes(b"old")
    path.write_bytes(b"new garbage")
    ConfigStore(path)
    assert path.with_name("tunables.json.corrupt").read_bytes() == b"new garbage"


def test_a_corrupt_state_file_falls_back_to_the_bak(path: Path) -> None:
    store = ConfigStore(path)
    store.patch(STEP)  # version 2, then version 3: the .bak holds version 2
    store.patch({"fusion": {"mode": "min"}})
    path.write_bytes(path.read_bytes()[:40])  # a torn write of version 3
    recovered = ConfigStore(path)
    t, v = recovered.current()
    assert v == 2 and t.traversability.step_critical_m == 0.1 and t.fusion.mode == "weighted_mean"
    assert recovered.recovered is not None and "tunables.json.bak" in recovered.recovered


def test_the_version_never_decreases_across_a_recovery(path: Path) -> None:
    path.with_name("tunables.json.bak").write_bytes(state(6, apply_patch(Tunables(), STEP)))
    path.write_bytes(json.dumps({"version": 7, "body": {"fusion": {"mode": "bogus"}}}).encode())
    t, v = ConfigStore(path).current()
    assert t.traversability.step_critical_m == 0.1 and v == 8  # the .bak's body, after the corrupt version 7
    # both unusable: defaults, after the highest version either shows
    path.write_bytes(json.dumps({"version": 9, "body": []}).encode())
    path.with_name("tunables.json.bak").write_bytes(json.dumps({"version": 12, "body": {"x": 1}}).encode())
    t, v = ConfigStore(path).current()
    assert t == Tunables() and v == 13


def test_a_missing_state_file_is_normal(path: Path) -> None:
    store = ConfigStore(path)
    assert store.current() == (Tunables(), 1) and store.recovered is None
    assert not path.exists()


def enospc(*args: object) -> None:
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("where", ["fsync", "write"])
def test_a_failed_write_raises_and_changes_nothing(path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   where: str) -> None:
    store = ConfigStore(path)
    store.patch(STEP)
    before, on_disk = store.current(), path.read_bytes()
    if where == "fsync":
        monkeypatch.setattr(os, "fsync", enospc)
    else:  # the .bak written, then the state file's write fails
        real_open = open

        def open_(file: str | Path, mode: str = "r", *args: object, **kwargs: object) -> object:
            if str(file) == str(path) + ".tmp":
                enospc()
            return real_open(file, mode, *args, **kwargs)  # type: ignore[call-overload]

        monkeypatch.setattr("builtins.open", open_)
    with pytest.raises(StateWriteError, match="No space left on device") as e:
        store.patch({"fusion": {"mode": "min"}})
    assert isinstance(e.value, ConfigError) and str(path) in str(e.value)
    assert store.current() == before
    assert path.read_bytes() == on_disk
    assert not path.with_name("tunables.json.tmp").exists()
    monkeypatch.undo()
    assert store.patch({"fusion": {"mode": "min"}})[1] == before[1] + 1  # nothing was skipped


def test_a_failed_directory_sync_rolls_the_state_file_back(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    store = ConfigStore(path)
    store.patch(STEP)
    on_disk = path.read_bytes()
    real_fsync, calls = os.fsync, []

    def fsync(fd: int) -> None:
        calls.append(fd)
        if len(calls) == 4:  # .bak.tmp, the directory, .tmp, the directory: the rename is done
            raise OSError(errno.EIO, "Input/output error")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(StateWriteError):
        store.patch({"fusion": {"mode": "min"}})
    assert path.read_bytes() == on_disk and store.current()[1] == 2


def test_a_patch_clears_the_recovery_note(path: Path) -> None:
    path.write_bytes(b"")
    store = ConfigStore(path)
    assert store.recovered is not None
    with pytest.raises(ValidationError):
        store.patch({"fusion": {"w_geometric": "heavy"}})
    assert store.recovered is not None  # a refused patch is no recovery
    store.patch(STEP)
    assert store.recovered is None


def test_the_initial_config_is_persisted_before_it_is_applied(path: Path, tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    initial = tmp_path / "initial.toml"
    initial.write_text("[fusion]\nmode = 'min'\n")
    store = ConfigStore(path, initial)
    assert store.current()[1] == 2 and stored(path)["body"]["fusion"]["mode"] == "min"
    monkeypatch.setattr(os, "fsync", enospc)
    full = ConfigStore(path, initial)  # a full disk does not stop the fuser: the stored state, flagged
    assert full.current() == store.current()
    assert full.recovered is not None and "initial config" in full.recovered and "No space" in full.recovered


def test_concurrent_patches_are_serialised(path: Path) -> None:
    store = ConfigStore(path)
    versions: list[int] = []
    barrier = threading.Barrier(8)

    def worker(i: int) -> None:
        barrier.wait()
        for j in range(5):
            versions.append(store.patch({"appearance": {"half_life_s": 1.0 + i + j / 10}})[1])

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sorted(versions) == list(range(2, 42))
    assert store.current()[1] == 41 and stored(path)["version"] == 41
    assert stored(path)["body"] == store.current()[0].model_dump()
