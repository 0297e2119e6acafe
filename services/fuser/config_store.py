"""The fuser's tunables: one immutable snapshot, swapped atomically, versioned and persisted."""

from __future__ import annotations

import json
import logging
import os
import threading
import tomllib
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from common.settings import Tunables, apply_patch

log = logging.getLogger(__name__)


def read_tree(path: Path) -> dict[str, Any]:
    """A tunables (sub)tree from a JSON or TOML file."""
    try:
        text = path.read_text()
        tree = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (OSError, ValueError) as e:
        raise ConfigError(f"config file {path}: {e}") from e
    if not isinstance(tree, dict):
        raise ConfigError(f"config file {path}: top level must be a table/object")
    return tree.get("body", tree) if "version" in tree else tree


class ConfigStore:
    """Current tunables and version. ``patch`` validates the whole tree before it swaps."""

    def __init__(self, state_path: Path | None, initial: Path | None = None) -> None:
        self._lock = threading.Lock()
        self.state_path = state_path
        self._tunables = Tunables()
        self._version = 1
        if state_path is not None and state_path.exists():
            stored = json.loads(state_path.read_text())
            self._tunables = Tunables.model_validate(stored["body"])
            self._version = int(stored["version"])
            log.info("tunables version %d loaded from %s", self._version, state_path)
        if initial is not None:
            self._tunables = apply_patch(self._tunables, read_tree(initial))
            self._version += 1
            self._persist()

    def current(self) -> tuple[Tunables, int]:
        with self._lock:
            return self._tunables, self._version

    def patch(self, update: dict[str, Any]) -> tuple[Tunables, int]:
        """Apply a partial update; raises pydantic.ValidationError and changes nothing on a bad one."""
        with self._lock:
            new = apply_patch(self._tunables, update)
            self._tunables, self._version = new, self._version + 1
            self._persist()
            return new, self._version

    def _persist(self) -> None:
        if self.state_path is None:
            return
        self.state_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.state_path.with_suffix(self.state_path.suffix + ".tmp")
        tmp.write_text(json.dumps({"version": self._version, "body": self._tunables.model_dump()}, indent=2))
        os.replace(tmp, self.state_path)
