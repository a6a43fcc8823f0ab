"""Typed errors of fejgraph. Every message names the key, factor, file, line or field at fault.

All derive from :class:`FejgraphError`, so callers can catch the family at once.
"""
from __future__ import annotations

from custom_factors.values import key_name  # noqa: F401 (re-exported: keys named in messages)


class FejgraphError(Exception):
    """Base class of every error fejgraph raises on purpose."""


class InvalidMeasurementError(FejgraphError, ValueError):
    """A measurement or value is NaN/inf, or geometrically invalid (behind the camera, negative disparity)."""


class CheiralityError(InvalidMeasurementError):
    """A point lies behind the camera or at zero depth."""


class UnknownKeyError(FejgraphError, KeyError):
    """A factor or query names a key that has no value in the estimator."""

    def __str__(self) -> str:  # KeyError quotes its argument; keep the plain message
        return str(self.args[0]) if self.args else "unknown key"


class DuplicateKeyError(FejgraphError, ValueError):
    """A key is inserted that already has a value."""


class MarginalizedKeyError(UnknownKeyError):
    """A factor touches a key that was already marginalized out of the window."""


class MissingTimestampError(FejgraphError, ValueError):
    """A new key was given without a timestamp."""


class UnderconstrainedError(FejgraphError, RuntimeError):
    """The linear system is singular; ``keys`` names the under-constrained variables."""

    def __init__(self, message: str, keys: tuple[int, ...] = ()):
        super().__init__(message)
        self.keys = tuple(keys)


class TriangulationError(FejgraphError, ValueError):
    """A feature cannot be triangulated (too little parallax, or behind a camera)."""


class TimestampError(FejgraphError, ValueError):
    """Timestamps are non-increasing, or a sensor stream has a gap."""


class DataFormatError(FejgraphError, ValueError):
    """A data or trajectory file is malformed; the message names file, line and field."""

    def __init__(self, path, line: int | None, field: str | None, reason: str):
        where = f"{path}"
        if line is not None:
            where += f", line {line}"
        if field is not None:
            where += f", field {field!r}"
        super().__init__(f"{where}: {reason}")
        self.path, self.line, self.field, self.reason = path, line, field, reason


class ConfigError(FejgraphError, ValueError):
    """A configuration value is not finite or out of its range; the message names the field."""


class OutputPathError(FejgraphError, OSError):
    """An output folder or file cannot be created or written; the message names the path and the cause."""
