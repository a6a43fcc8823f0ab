"""Array-backed estimator state: values, first estimates and frozen flags, one slot per key.

Each variable kind keeps contiguous arrays so that the batched linearization
gathers all factors' values with one fancy-indexing operation. Kinds:

========  ===========  ======  ==========================================
kind      value        dim     retraction ``x (+) d``
========  ===========  ======  ==========================================
Pose3     (4, 4)       6       ``T Exp(d)`` (GTSAM's chart, ``[rot, trans]``)
Point3    (3,)         3       ``p + d`` (landmarks, velocities)
Bias      (6,)         6       ``b + d`` (``imuBias.ConstantBias``, ``[acc, gyro]``)
========  ===========  ======  ==========================================
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from custom_factors.lie import se3_exp, se3_inv, se3_log
from fejgraph.errors import DuplicateKeyError, InvalidMeasurementError, UnknownKeyError, key_name

POSE, POINT, BIAS = "Pose3", "Point3", "Bias"
KIND_DIM = {POSE: 6, POINT: 3, BIAS: 6}
KIND_SHAPE = {POSE: (4, 4), POINT: (3,), BIAS: (6,)}


def kind_of(value) -> str:
    """The kind of a user value (gtsam.Pose3, 3-vector, gtsam.imuBias.ConstantBias)."""
    if isinstance(value, gtsam.Pose3):
        return POSE
    if isinstance(value, gtsam.imuBias.ConstantBias):
        return BIAS
    arr = np.asarray(value, dtype=float)
    if arr.shape == (4, 4):
        return POSE
    if arr.shape == (3,):
        return POINT
    if arr.shape == (6,):
        return BIAS
    raise TypeError(f"unsupported value type {type(value).__name__} with shape {getattr(arr, 'shape', None)}")


def to_array(value, kind: str) -> np.ndarray:
    if kind == POSE:
        return value.matrix() if isinstance(value, gtsam.Pose3) else np.asarray(value, dtype=float)
    if kind == BIAS and isinstance(value, gtsam.imuBias.ConstantBias):
        return np.asarray(value.vector(), dtype=float)
    return np.asarray(value, dtype=float).reshape(KIND_SHAPE[kind])


def to_gtsam(arr: np.ndarray, kind: str):
    if kind == POSE:
        return gtsam.Pose3(arr)
    if kind == BIAS:
        return gtsam.imuBias.ConstantBias(arr[:3], arr[3:])
    return np.array(arr, dtype=float)


def retract(kind: str, x: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Batched ``x (+) d`` for one kind."""
    return x @ se3_exp(d) if kind == POSE else x + d


def local(kind: str, x0: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Batched ``x (-) x0`` (``Log(x0^-1 x)`` for poses)."""
    return se3_log(se3_inv(x0) @ x) if kind == POSE else x - x0


@dataclass
class _KindArrays:
    value: np.ndarray
    fe: np.ndarray
    has_fe: np.ndarray
    used: np.ndarray


class State:
    """Values of the active keys, their first estimates, and which keys are frozen."""

    def __init__(self, capacity: int = 256) -> None:
        self.slot: dict[int, tuple[str, int]] = {}
        self.frozen: set[int] = set()
        self._arr: dict[str, _KindArrays] = {}
        for kind, shape in KIND_SHAPE.items():
            self._arr[kind] = _KindArrays(np.zeros((capacity,) + shape), np.zeros((capacity,) + shape),
                                          np.zeros(capacity, bool), np.zeros(capacity, bool))
        self._free: dict[str, list[int]] = {k: list(range(capacity - 1, -1, -1)) for k in KIND_SHAPE}
        self._sorted: tuple[np.ndarray, np.ndarray] | None = None  # lookup for slots(), see _sorted_slots

    # --- keys -------------------------------------------------------------------------------
    def __contains__(self, key: int) -> bool:
        return key in self.slot

    def kind(self, key: int) -> str:
        return self._lookup(key)[0]

    def keys(self) -> list[int]:
        return list(self.slot)

    def _lookup(self, key: int) -> tuple[str, int]:
        try:
            return self.slot[key]
        except KeyError:
            raise UnknownKeyError(f"key {key_name(key)} has no value in the estimator") from None

    def insert(self, key: int, value) -> None:
        if key in self.slot:
            raise DuplicateKeyError(f"key {key_name(key)} already has a value; it cannot be inserted twice")
        kind = kind_of(value)
        arr = to_array(value, kind)
        if not np.all(np.isfinite(arr)):
            raise InvalidMeasurementError(f"value of key {key_name(key)} is not finite: {arr.ravel()}")
        if not self._free[kind]:
            self._grow(kind)
        s = self._free[kind].pop()
        a = self._arr[kind]
        a.value[s], a.has_fe[s], a.used[s] = arr, False, True
        self.slot[key] = (kind, s)
        self._sorted = None

    def _grow(self, kind: str) -> None:
        a = self._arr[kind]
        n = len(a.used)
        self._arr[kind] = _KindArrays(*(np.concatenate([x, np.zeros_like(x)]) for x in (a.value, a.fe, a.has_fe, a.used)))
        self._free[kind] = list(range(2 * n - 1, n - 1, -1)) + self._free[kind]

    def remove(self, keys) -> None:
        for k in keys:
            kind, s = self.slot.pop(k)
            self._sorted = None
            a = self._arr[kind]
            a.used[s] = a.has_fe[s] = False
            self._free[kind].append(s)
            self.frozen.discard(k)

    # --- values -----------------------------------------------------------------------------
    def value(self, key: int) -> np.ndarray:
        kind, s = self._lookup(key)
        return self._arr[kind].value[s].copy()

    def set_value(self, key: int, arr: np.ndarray) -> None:
        kind, s = self._lookup(key)
        self._arr[kind].value[s] = arr

    def first_estimate(self, key: int) -> np.ndarray | None:
        kind, s = self._lookup(key)
        a = self._arr[kind]
        return a.fe[s].copy() if a.has_fe[s] else None

    def first_estimate_exists(self, key: int) -> bool:
        kind, s = self._lookup(key)
        return bool(self._arr[kind].has_fe[s])

    def record_first_estimate(self, key: int) -> bool:
        """Set the first estimate of ``key`` to its current value unless it has one."""
        kind, s = self._lookup(key)
        a = self._arr[kind]
        if a.has_fe[s]:
            return False
        a.fe[s], a.has_fe[s] = a.value[s], True
        return True

    def slots(self, keys) -> np.ndarray:
        """Slot of each key (KeyError for a key without a value)."""
        if isinstance(keys, np.ndarray) and keys.dtype == np.int64 and len(keys) > 32:
            ks, ss = self._sorted_slots()
            pos = np.minimum(np.searchsorted(ks, keys), max(len(ks) - 1, 0))
            if len(ks) and np.array_equal(ks[pos], keys):
                return ss[pos]
            missing = keys[ks[pos] != keys] if len(ks) else keys
            raise KeyError(int(missing[0]))
        return np.fromiter((self.slot[k][1] for k in keys), dtype=np.int64, count=len(keys))

    def _sorted_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """Active keys sorted (int64) and their slots, rebuilt after the key set changed."""
        if self._sorted is None:
            ks = np.fromiter(self.slot, dtype=np.int64, count=len(self.slot))
            ss = np.fromiter((s for _, s in self.slot.values()), dtype=np.int64, count=len(self.slot))
            order = np.argsort(ks, kind="stable")
            self._sorted = (ks[order], ss[order])
        return self._sorted

    def has_first_estimate(self, kind: str, slots: np.ndarray) -> np.ndarray:
        return self._arr[kind].has_fe[slots]

    def gather(self, kind: str, slots: np.ndarray, mixed: bool = False) -> np.ndarray:
        """Values at ``slots``; with ``mixed`` the first estimate where one exists (the FEJ point)."""
        a = self._arr[kind]
        v = a.value[slots]
        if mixed:
            h = a.has_fe[slots]
            if h.any():
                v[h] = a.fe[slots[h]]
        return v

    def snapshot(self) -> dict:
        """Deep copy of every array and map (for transactional updates)."""
        return {"slot": dict(self.slot), "frozen": set(self.frozen),
                "arr": {k: _KindArrays(a.value.copy(), a.fe.copy(), a.has_fe.copy(), a.used.copy()) for k, a in self._arr.items()},
                "free": {k: list(v) for k, v in self._free.items()}}

    def restore(self, snap: dict) -> None:
        self.slot, self.frozen = dict(snap["slot"]), set(snap["frozen"])
        self._sorted = None
        self._arr = {k: _KindArrays(a.value.copy(), a.fe.copy(), a.has_fe.copy(), a.used.copy()) for k, a in snap["arr"].items()}
        self._free = {k: list(v) for k, v in snap["free"].items()}

    def gtsam_value(self, key: int, mixed: bool = False):
        kind, s = self._lookup(key)
        a = self._arr[kind]
        arr = a.fe[s] if (mixed and a.has_fe[s]) else a.value[s]
        return to_gtsam(arr, kind)

    def gtsam_values(self, keys, mixed: bool = False) -> gtsam.Values:
        out = gtsam.Values()
        for k in keys:
            out.insert(k, self.gtsam_value(k, mixed))
        return out
