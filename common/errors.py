"""The project's exception hierarchy. Messages carry the offending values."""

from __future__ import annotations


class TerrainError(Exception):
    """Base of every error this project raises on purpose."""


class DecodeError(TerrainError):
    """A wire payload does not match its schema.

    ``kind`` is a short stable label (``schema``, ``dtype``, ``shape``, ...) used for counting.
    """

    def __init__(self, field: str, expected: object, got: object, kind: str = "invalid") -> None:
        self.field = field
        self.expected = expected
        self.got = got
        self.kind = kind
        super().__init__(f"{field}: expected {expected}, got {got}")


class InvalidInput(TerrainError):
    """A well-formed message whose content cannot be used (NaN poses, empty clouds, size limits)."""

    def __init__(self, what: str, detail: str, kind: str = "invalid") -> None:
        self.what = what
        self.kind = kind
        super().__init__(f"{what}: {detail}")


class GeometryMismatch(TerrainError):
    """Two grids or arrays that must share a geometry do not."""

    def __init__(self, what: str, expected: object, got: object) -> None:
        super().__init__(f"{what}: expected {expected}, got {got}")


class ConfigError(TerrainError):
    """A configuration value or file is unusable."""


class ModelError(TerrainError):
    """A segmentation model file is missing or does not have the expected interface."""

    def __init__(self, path: str, detail: str) -> None:
        self.path = path
        super().__init__(f"model {path}: {detail}")


class StateWriteError(ConfigError):
    """Persisted state could not be written (disk full, I/O error, read-only file system); nothing changed."""


class TransformError(TerrainError, LookupError):
    """A transform cannot be looked up: unknown frame, no path between frames, or a stamp outside
    the history beyond the tolerance."""

    def __init__(self, what: str, detail: str, kind: str = "lookup") -> None:
        self.what = what
        self.kind = kind
        super().__init__(f"{what}: {detail}")
