"""Range checks of configuration dataclasses: every number finite, and in the range its field needs."""
from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Iterable

from fejgraph.errors import ConfigError

__all__ = ["check_numbers", "Choices"]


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
