"""The fuser's tunables: one immutable snapshot, swapped atomically, versioned and persisted durably.

The state file (``state_path``) holds ``{"version": int, "body": {...}}``. Every change is written to disk
(temp file, fsync, rename, fsync of the directory) before it is applied in memory, and the previous good
state is kept next to it as ``<name>.bak``. A state file that cannot be used at start is moved aside to
``<name>.corrupt`` and the store starts from the ``.bak`` copy, else from defaults, noting why in
:attr:`ConfigStore.recovered`.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from common.errors import ConfigError, StateWriteError
from common.settings import Tunables, apply_patch

log = logging.getLogger(__name__)


def read_tree(path: Path) -> dict[str, Any]:
    """A tunables (sub)tree from a JSON or TOML file.

    Raises:
        ConfigError: the file cannot be read or parsed, or its top level is not a table/object.
    """
    try:
        text = path.read_text()
        tree = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (OSError, ValueError) as e:
        raise ConfigError(f"config file {path}: {e}") from e
    if not isinstance(tree, dict):
        raise ConfigError(f"config file {path}: top level must be a table/object")
    return tree.get("body", tree) if "version" in tree else tree


def sibling(path: Path, suffix: str) -> Path:
    """``path`` with ``suffix`` appended to its name (``tunables.json`` -> ``tunables.json.bak``)."""
    return path.with_name(path.name + suffix)


class UnusableState(Exception):
    """A state file that cannot be loaded: ``reason`` says why, ``version`` is its version if readable."""

    def __init__(self, reason: str, version: int | None = None) -> None:
        self.reason = reason
        self.version = version
        super().__init__(reason)


def load_state(path: Path) -> tuple[Tunables, int]:
    """The tunables and version stored in ``path``.

    Raises:
        FileNotFoundError: there is no such file.
        UnusableState: the file is unreadable, empty, not JSON, not ``{"version": int, "body": {...}}``, or its
            body does not validate.
    """
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise
    except OSError as e:
        raise UnusableState(f"cannot be read ({e})") from e
    if not raw.strip():
        raise UnusableState("is empty")
    try:
        stored = json.loads(raw)
    except ValueError as e:  # JSONDecodeError and UnicodeDecodeError both
        raise UnusableState(f"is not JSON ({e})") from e
    if not isinstance(stored, dict):
        raise UnusableState(f"is a JSON {type(stored).__name__}, not an object")
    version = stored.get("version")
    # bool is an int subclass; ``true`` is no version
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise UnusableState(f"has no positive integer 'version' (got {version!r})")
    body = stored.get("body")
    if not isinstance(body, dict):
        raise UnusableState("has no 'body' object", version)
    try:
        return Tunables.model_validate(body), version
    except ValidationError as e:
        first = e.errors(include_url=False, include_input=False)[0]
        where = ".".join(str(p) for p in first["loc"])
        more = f" (and {e.error_count() - 1} more)" if e.error_count() > 1 else ""
        raise UnusableState(f"has a body that does not validate: {where}: {first['msg']}{more}", version) from e


def fsync_dir(directory: Path) -> None:
    """Make the renames in ``directory`` durable. Raises OSError."""
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_durably(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically and durably: a crash leaves either the old or the new file.

    Raises:
        OSError: the write, a flush, an fsync or the rename failed (ENOSPC, EIO, EROFS, ...); ``path`` is
            then unchanged and the temp file removed.
    """
    tmp = sibling(path, ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def encode_state(tunables: Tunables, version: int) -> bytes:
    """The state file's content for ``tunables`` at ``version``."""
    return json.dumps({"version": version, "body": tunables.model_dump()}, indent=2).encode()


class ConfigStore:
    """Current tunables and version. ``patch`` validates the whole tree and persists it before it swaps.

    ``recovered`` is ``None``, or a one-line note saying which state file could not be used at start and
    why (or that the initial config could not be written); the next successful ``patch`` clears it.

    Raises (constructor):
        ConfigError: ``initial`` cannot be read or parsed.
        pydantic.ValidationError: ``initial`` applied to the stored tunables does not validate.
    """

    def __init__(self, state_path: Path | None, initial: Path | None = None) -> None:
        # held by writers only, across validate + persist + swap; readers use the snapshot below
        self._lock = threading.Lock()
        self.state_path = state_path
        self.recovered: str | None = None
        # one tuple, replaced as a whole, so that a reader never sees a body with another version
        self._snapshot: tuple[Tunables, int] = (Tunables(), 1)
        if state_path is not None:
            self._load(state_path)
        if initial is not None:
            with self._lock:
                t, v = self._snapshot
                try:
                    self._commit(apply_patch(t, read_tree(initial)), v + 1)
                except StateWriteError as e:
                    # a full disk must not keep the fuser down: run on the stored tunables, report degraded
                    note = f"initial config {initial} not applied: {e}"
                    log.error("%s", note)
                    self.recovered = f"{self.recovered}; {note}" if self.recovered else note

    def current(self) -> tuple[Tunables, int]:
        """The current tunables and their version (lock-free)."""
        return self._snapshot

    def patch(self, update: dict[str, Any]) -> tuple[Tunables, int]:
        """Apply a partial update: validate the merged tree, write it durably, then swap it in.

        Concurrent patches are serialised; versions strictly increase. Clears ``recovered``.

        Raises:
            pydantic.ValidationError: the merged tree does not validate; nothing changes.
            StateWriteError: the state could not be written (disk full, I/O error, read-only file system);
                nothing changes, in memory or on disk.
        """
        with self._lock:
            t, v = self._snapshot
            new = self._commit(apply_patch(t, update), v + 1)
            self.recovered = None
            return new

    def _commit(self, tunables: Tunables, version: int) -> tuple[Tunables, int]:
        """Persist, then swap in; the caller holds the lock. Raises StateWriteError."""
        self._persist(tunables, version)
        self._snapshot = (tunables, version)
        return self._snapshot

    def _persist(self, tunables: Tunables, version: int) -> None:
        """Write the new state; first the one it replaces to ``.bak``. Raises StateWriteError."""
        if self.state_path is None:
            return
        path = self.state_path
        data = encode_state(tunables, version)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.exists():
                # the in-memory snapshot rather than a copy of the file: it is known to validate
                write_durably(sibling(path, ".bak"), encode_state(*self._snapshot))
            write_durably(path, data)
        except OSError as e:
            self._roll_back(path, data)
            raise StateWriteError(f"cannot write the tunables state file {path}: {e}") from e

    def _roll_back(self, path: Path, written: bytes) -> None:
        """After a failed write: if the new state did reach ``path`` (only its directory's fsync failed), put
        the current one back, so that a restart does not resurrect a change the client was told failed."""
        try:
            if path.read_bytes() != written:
                return
        except OSError:
            return
        try:
            write_durably(path, encode_state(*self._snapshot))
        except OSError as e:
            log.error("tunables state file %s holds a change that was not applied: %s", path, e)

    def _load(self, path: Path) -> None:
        """Start from ``path``; from its ``.bak`` or defaults if it cannot be used (never raises)."""
        try:
            self._snapshot = load_state(path)
            log.info("tunables version %d loaded from %s", self._snapshot[1], path)
            return
        except FileNotFoundError:
            return
        except UnusableState as e:
            bad = e
        seen = [bad.version] if bad.version is not None else []
        corrupt = sibling(path, ".corrupt")
        moved = False
        try:
            os.replace(path, corrupt)
            moved = True
            fsync_dir(path.parent)
            aside = f"moved to {corrupt.name}"
        except OSError as e:
            aside = f"moved to {corrupt.name} (not synced: {e})" if moved else f"could not be moved aside ({e})"
        bak = sibling(path, ".bak")
        try:
            t, v = load_state(bak)
            if bad.version is not None and bad.version >= v:
                v = bad.version + 1
            self._snapshot, origin = (t, v), f"started from {bak.name}"
        except (FileNotFoundError, UnusableState) as e:
            if isinstance(e, UnusableState) and e.version is not None:
                seen.append(e.version)
            self._snapshot = (Tunables(), max(seen) + 1 if seen else 1)
            origin = "started from defaults"
        self.recovered = (f"state file {path} {bad.reason}: {aside}, {origin} "
                          f"(version {self._snapshot[1]})")
        log.warning("%s", self.recovered)
        if moved:
            try:
                # so that a restart before the next PATCH loads this state, not defaults at version 1
                self._persist(*self._snapshot)
            except StateWriteError as e:
                log.error("%s", e)
