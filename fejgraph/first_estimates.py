"""The first-estimate (FEJ) store.

The first estimate of a key is its estimate at the moment it first entered the
Markov blanket ``x_R`` of a marginalization (Chen et al., Alg. 1: "If x_R is
connected to x_M && in the nullspace && not FEJ'ed: set its current estimate as
FEJ value"; Dong-Si & Mourikis, Sec. 4). It is recorded once and never changed
while the key is active; :meth:`FirstEstimates.discard` forgets it when the key
leaves the window.

Factors look values up through :meth:`FirstEstimates.get` (``None`` when the key
has no first estimate), so any object with that method can stand in for it in
``custom_factors`` (which must not import ``fejgraph``).
"""
from __future__ import annotations

from collections.abc import Iterable, Iterator

import gtsam
import numpy as np

from custom_factors.values import mixed_values
from fejgraph.errors import DuplicateKeyError, key_name


def _copy_value(value):
    if isinstance(value, np.ndarray):
        return np.array(value, dtype=float, copy=True)
    if isinstance(value, (gtsam.Pose3, gtsam.Pose2)):
        return type(value)(value)
    if isinstance(value, gtsam.Rot3):                  # the bindings have no copy constructor for these two
        return gtsam.Rot3(value.matrix())
    if isinstance(value, gtsam.NavState):
        return gtsam.NavState(value.pose(), value.velocity())
    return value


class FirstEstimates:
    """Map from GTSAM key to the value its Jacobians are evaluated at (its first estimate)."""

    def __init__(self) -> None:
        self._values: dict[int, object] = {}

    def record(self, key: int, value) -> bool:
        """Record ``value`` as the first estimate of ``key`` unless it has one; return True if recorded."""
        if key in self._values:
            return False
        self._values[key] = _copy_value(value)
        return True

    def set(self, key: int, value) -> None:
        """Record a first estimate, refusing to overwrite one (first estimates are never changed)."""
        if key in self._values:
            raise DuplicateKeyError(f"key {key_name(key)} already has a first estimate; first estimates are never changed")
        self._values[key] = _copy_value(value)

    def get(self, key: int):
        """The first estimate of ``key`` or ``None``."""
        return self._values.get(key)

    def has(self, key: int) -> bool:
        return key in self._values

    __contains__ = has

    def discard(self, keys: Iterable[int]) -> None:
        """Forget the first estimates of keys that left the estimator (pruning)."""
        for k in keys:
            self._values.pop(k, None)

    def keys(self) -> list[int]:
        return list(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __iter__(self) -> Iterator[int]:
        return iter(self._values)

    def mixed_values(self, current: gtsam.Values, keys: Iterable[int]) -> gtsam.Values:
        """The mixed linearization point for ``keys``: first estimate where one exists, else current
        (:func:`custom_factors.values.mixed_values`; every key must be in ``current``)."""
        return mixed_values(current, keys, self)
