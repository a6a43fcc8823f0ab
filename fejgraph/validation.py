"""Checks of settings: numbers of configuration dataclasses finite and in range, names out of a closed set."""
from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Iterable, Sequence

from fejgraph.errors import ConfigError

__all__ = ["check_numbers", "Choices", "parse_names"]


class Choices(dict):
    """A closed set of named alternatives: name -> one-line meaning, with its ``default`` and a ``check``."""

    def __init__(self, what: str, meanings: dict, default: str):
        super().__init__(meanings)
        self.what = what
        self.default = self.check(default)

    def check(self, name: str) -> str:
        """``name`` if it is one of the alternatives, else ``ValueError`` naming them."""
        if name not in self:
            raise ValueError(f"unknown {self.what} {name!r}; choose from {', '.join(self)}")
        return name


def parse_names(spec: str | Sequence[str], known: Sequence[str], what: str,
                error: type[Exception] = ConfigError) -> list[str]:
    """Comma-separated names (or a sequence) lower-cased, blanks skipped, unique in order; ``error`` naming
    an unknown one and the known ones, or saying that none was given."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out: list[str] = []
    for s in items:
        s = s.strip().lower()
        if not s:
            continue
        if s not in known:
            raise error(f"unknown {what} {s!r}; choose from {', '.join(known)}")
        if s not in out:
            out.append(s)
    if not out:
        raise error(f"no {what} given")
    return out


def _numbers(value) -> list[float] | None:
    """The numbers a field holds (a number, or a tuple/list of numbers), None if it holds none."""
    if isinstance(value, bool) or value is None:
        return None
    if isinstance(value, numbers.Real):
        return [float(value)]
    if isinstance(value, (tuple, list)) and value and all(isinstance(v, numbers.Real) and not isinstance(v, bool)
                                                          for v in value):
        return [float(v) for v in value]
    return None


def check_numbers(cfg, positive: Iterable[str] = (), non_negative: Iterable[str] = ()) -> None:
    """Raise :class:`~fejgraph.errors.ConfigError` naming the first numeric field of the dataclass
    ``cfg`` (a number or a tuple of numbers; ``None`` is skipped) that is not finite, or that is
    listed in ``positive`` and not > 0, or in ``non_negative`` and not >= 0."""
    positive, non_negative = set(positive), set(non_negative)
    name = type(cfg).__name__
    for f in dataclasses.fields(cfg):
        vals = _numbers(getattr(cfg, f.name))
        if vals is None:
            continue
        bad = next((v for v in vals if not math.isfinite(v)), None)
        if bad is not None:
            raise ConfigError(f"{name}.{f.name} must be finite, got {getattr(cfg, f.name)!r}")
        if f.name in positive and min(vals) <= 0:
            raise ConfigError(f"{name}.{f.name} must be > 0, got {getattr(cfg, f.name)!r}")
        if f.name in non_negative and min(vals) < 0:
            raise ConfigError(f"{name}.{f.name} must be >= 0, got {getattr(cfg, f.name)!r}")
