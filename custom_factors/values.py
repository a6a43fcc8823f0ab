"""Typed access to ``gtsam.Values`` without knowing a value's type, and the FEJ mixed point.

``gtsam.Values`` holds any type GTSAM knows (Pose2/3, Rot2/3, Point2/3, Unit3, NavState,
``imuBias.ConstantBias``, vectors of any size, calibrations, cameras, ...), but Python has no typed
``Values.at``: :func:`value_type` reads the stored type once per key from GTSAM's own type-mismatch
message (one failed ``atDouble``: about 7 us) or a likely accessor, and :func:`value_at` then reads
the value with ``Values.at<Type>`` (``fejgraph`` uses them too; :func:`key_name` names a key in
messages). Callers that read the same key again and again pass a ``cache`` dict that remembers
each key's accessor.

The *mixed point* of a factor (DESIGN.md, "FEJ semantics") holds, for each of its keys,
the key's first estimate where one exists and its current value otherwise:
:func:`mixed_values` builds it once, :class:`MixedPoint` builds it for the same keys again
and again in a few microseconds (what :func:`custom_factors.wrap.fej_wrap` does per linearization).
"""
from __future__ import annotations

from collections.abc import Iterable

import re

import gtsam
import numpy as np

__all__ = ["value_type", "typed_value", "getter_for", "value_at", "insert_value", "MixedPoint", "mixed_values",
           "key_dims", "pose_matrix", "point_array", "key_name"]

_STORED = re.compile(r"type stored in Values is gtsam::GenericValue<(.+?)\s*> but requested")
_EIGEN = re.compile(r"Eigen::Matrix<double, (-?\d+), (-?\d+)")
_TEMPLATE = re.compile(r"^(\w+)<(\w+)>$")
#: GTSAM's templated C++ names whose ``Values`` accessor is named otherwise
_TEMPLATE_NAMES = {"SO<3>": "SO3", "SO<4>": "SO4", "SO<-1>": "SOn", "ExtendedPose3<-1, void>": "ExtendedPose3d",
                   "ExtendedPose3<2, void>": "Se23"}

def _name_of(cpp: str) -> str:
    m = _EIGEN.match(cpp)
    if m:
        rows, cols = int(m.group(1)), int(m.group(2))
        if cols == 1:
            return {2: "Point2", 3: "Point3"}.get(rows, "Vector")
        return "Matrix"
    name = cpp.replace("gtsam::", "").replace("imuBias::", "")
    name = _TEMPLATE_NAMES.get(name, name)
    m = _TEMPLATE.match(name)
    if m:      # PinholeCamera<Cal3_S2> -> PinholeCameraCal3_S2, PinholePose<Cal3DS2> -> PinholePoseCal3DS2
        name = m.group(1) + m.group(2)
    return name


#: likely types per tangent dimension, tried first by their accessor (a success costs ~1 us, a
#: type-mismatch exception far more)
_LIKELY = {1: ("Double",), 2: ("Point2", "Unit3"), 3: ("Pose2", "Point3", "Rot3"), 6: ("Pose3", "ConstantBias"),
           9: ("NavState",)}


def value_type(values: gtsam.Values, key: int, dim: int | None = None) -> str:
    """The accessor name of the type stored at ``key`` (``"Pose3"``, ``"Vector"``, ``"NavState"``, ...)."""
    for name in _LIKELY.get(dim, ()):
        try:
            getattr(values, f"at{name}")(key)
        except RuntimeError:
            continue
        if name in ("Point2", "Point3"):      # a dynamic Vector also reads as a fixed-size point
            break
        return name
    try:
        values.atDouble(key)
        return "Double"
    except RuntimeError as e:
        m = _STORED.search(str(e))
        if m is None:
            raise
        return _name_of(m.group(1))


def typed_value(values: gtsam.Values, key: int, type_name: str):
    """``values.at<type_name>(key)`` (dynamic vectors as ``atVector``)."""
    return getattr(values, f"at{type_name}")(key)


def getter_for(values: gtsam.Values, key: int, cache: dict | None = None) -> str:
    """Name of the ``gtsam.Values`` accessor that reads ``key`` (``"at" +`` :func:`value_type`;
    remembered in ``cache``)."""
    if cache is not None:
        name = cache.get(key)
        if name is not None:
            return name
    if not values.exists(key):
        raise KeyError(f"key {key_name(key)} has no value in the Values")
    name = "at" + value_type(values, key)
    if cache is not None:
        cache[key] = name
    return name


def value_at(values: gtsam.Values, key: int, cache: dict | None = None):
    """The value stored under ``key`` whatever its type (Pose3, vector/Point3, bias, NavState, ...)."""
    return getattr(values, getter_for(values, key, cache))(key)


# pybind11 resolves ``Values.insert(key, value)`` by trying its ~46 overloads in order; the
# late ones (ConstantBias, NavState, double) cost about 25 us that way, 8 us when named by
# keyword, and inserting a one-entry ``Values`` (overload 1) costs 0.4 us.
# A numpy array is inserted as a dynamic Vector unless named: Point2/Point3 and Matrix by keyword.
_INSERT_KW = {"atPose3": "pose3", "atVector": "vector", "atConstantBias": "constant_bias",
              "atNavState": "nav_state", "atPose2": "pose2", "atRot3": "rot3", "atDouble": "c",
              "atPoint2": "point2", "atPoint3": "point3", "atMatrix": "matrix"}


def insert_value(values: gtsam.Values, key: int, value, getter: str | None = None) -> None:
    """Insert ``value`` under ``key``; ``getter`` names the key's type (a (4, 4) array becomes a Pose3)."""
    if isinstance(value, np.ndarray):
        value = np.asarray(value, dtype=float)
        if getter == "atPose3" or (getter is None and value.shape == (4, 4)):
            value = gtsam.Pose3(value)
            getter = "atPose3"
    kw = _INSERT_KW.get(getter)
    if kw is not None:
        try:
            values.insert(key, **{kw: value})
            return
        except TypeError:
            pass
    values.insert(key, value)


class MixedPoint:
    """Builds the mixed linearization point of a fixed key list, caching what does not change.

    The keys without a first estimate are copied from the current values in C++
    (``Values.extract``, under 1 us); each first estimate is inserted from a one-entry
    ``gtsam.Values`` built once and reused while ``first_estimates.get(key)`` returns the
    same object (a store whose entries never change, like ``fejgraph.FirstEstimates``;
    do not mutate a recorded first estimate in place).
    """

    def __init__(self, keys: Iterable[int], first_estimates) -> None:
        self.keys = [int(k) for k in keys]
        self._get = None if first_estimates is None else first_estimates.get
        self._getters: dict[int, str] = {}
        self._fe_cache: dict[int, tuple[object, gtsam.Values]] = {}

    def first_estimates(self) -> list:
        """``first_estimates.get(key)`` for each key (``None`` where a key has none)."""
        if self._get is None:
            return [None] * len(self.keys)
        return [self._get(k) for k in self.keys]

    def build(self, current: gtsam.Values, fes: list | None = None) -> gtsam.Values:
        """The mixed point: first estimate where ``fes`` has one, else the value in ``current``."""
        if fes is None:
            fes = self.first_estimates()
        missing = [k for k in self.keys if not current.exists(k)]
        if missing:
            raise KeyError(f"keys {[key_name(k) for k in missing]} have no value in the Values")
        out = current.extract([k for k, fe in zip(self.keys, fes) if fe is None])
        for k, fe in zip(self.keys, fes):
            if fe is None:
                continue
            cached = self._fe_cache.get(k)
            if cached is None or cached[0] is not fe:
                one = gtsam.Values()
                insert_value(one, k, fe, getter_for(current, k, self._getters))
                cached = self._fe_cache[k] = (fe, one)
            out.insert(cached[1])
        return out


def mixed_values(current: gtsam.Values, keys: Iterable[int], first_estimates) -> gtsam.Values:
    """The mixed linearization point of ``keys``: first estimate where one exists, else current.

    ``first_estimates`` is any object with ``.get(key) -> value or None`` (or ``None``).
    """
    return MixedPoint(keys, first_estimates).build(current)


def key_dims(values: gtsam.Values, keys: Iterable[int]) -> list[int]:
    """Tangent dimension of each key's value, in the order of ``keys``."""
    keys = [int(k) for k in keys]
    dims = values.extract(keys).dims()
    return [int(dims[k]) for k in keys]


def pose_matrix(value) -> np.ndarray:
    """A Pose3 (or a (4, 4) array) as a (4, 4) float array."""
    m = value.matrix() if hasattr(value, "matrix") else np.asarray(value, dtype=float)
    if m.shape != (4, 4):
        raise ValueError(f"expected a Pose3 or a (4, 4) matrix, got shape {m.shape}")
    return m


def point_array(value) -> np.ndarray:
    """A Point3 (or any length-3 array) as a (3,) float array."""
    p = np.asarray(value, dtype=float).reshape(-1)
    if p.shape != (3,):
        raise ValueError(f"expected a Point3 of 3 coordinates, got {p.size}")
    return p


def key_name(key: int) -> str:
    """Human-readable name of a GTSAM key (``x12`` for symbols, the integer otherwise)."""
    try:
        sym = gtsam.Symbol(key)
        ch = chr(sym.chr())
        if ch.isalpha():
            return f"{ch}{sym.index()}"
    except Exception:  # pragma: no cover
        pass
    return str(key)
