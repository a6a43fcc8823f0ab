"""GTSAM value types on the core state's kinds: Pose2, Rot3, Rot2, Point2, short vectors, Double.

The core state (:mod:`fejgraph.state`) holds three kinds: Pose3, Point3 (any 3-vector) and
Bias (``imuBias.ConstantBias``). :class:`fejgraph.fixed_lag.FixedLagSmoother` accepts more
GTSAM types by *embedding* each in a core kind, with an exact pinning factor (a batched
kernel, sigma 1) on the directions it does not use:

=============================  ===============  ===================================  ====================
GTSAM type                     core kind        tangent columns used                 pinned (zero)
=============================  ===============  ===================================  ====================
Pose3, Point3/Vector3, Bias    themselves       all                                  --
Pose2                          Pose3 (planar)   ``(x, y, theta) -> (v_x, v_y, w_z)``  ``R[2,0], R[2,1], t_z``
Rot3                           Pose3            ``w``                                 ``t``
Rot2                           Pose3            ``w_z``                               ``R[2,0], R[2,1], t``
Point2, Vector1, Vector2,
Double                         Point3           leading components                    the rest
Vector4, Vector5, Vector6      Bias             leading components                    the rest
=============================  ===============  ===================================  ====================

Why it is exact. SE(2) is a subgroup of SE(3) (rotations about z, translations in the
plane), so the core's retraction ``T Exp(d)`` with ``d = (0, 0, theta, x, y, 0)`` stays
planar and equals ``gtsam.Pose2.retract`` (GTSAM 4.3: the SE(2) exponential), and GTSAM's
Pose2 Jacobians (in that chart) are the columns ``(3, 4, 2)`` of the Pose3 Jacobian. At
every embedded value the embedded factors have zero Jacobian columns on the pinned
directions and the pins zero columns on the used ones, so the information matrix is
block-decoupled: the estimate, the steps and the covariance of the used directions do not
depend on the pins (nor on their sigma), and the pinned directions never move (their
residual is zero and so is their step). Marginal priors inherit the decoupling; the
embedded keys get first estimates like any Pose3/Point3 key. Vectors of 4-6 components
ride on the Bias kind and so get no first estimate (the core freezes no biases).

A native Pose2 kind in :mod:`fejgraph.state` (value (3, 3), dim 3, retract ``T Exp(d)``,
local ``Log(T0^-1 T)``) would save the three pinned columns per key and the conversion in
each native factor's callback; it is not needed for correctness.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import gtsam
import numpy as np

from custom_factors.lie import skew
from fejgraph.errors import key_name
from fejgraph.state import BIAS, KIND_DIM, POINT, POSE

__all__ = ["ValueSpec", "PosePin", "VectorPin", "read_value", "vector_spec", "SPEC_POSE3", "SPEC_POINT3",
           "SPEC_BIAS", "SPEC_POSE2", "SPEC_ROT3", "SPEC_ROT2", "SPEC_DOUBLE", "ACCESSOR_TYPES", "ACCESSOR_DIMS"]


# ============================================================================ pinning kernels
@dataclass(frozen=True, eq=False)
class PosePin:
    """Holds the Pose3 directions an embedded Pose2/Rot2/Rot3 does not use: ``R[2,0], R[2,1]``
    (tilt) and translation components ``t[axes]``; zero at every embedded value.

    With ``r = R[2, :]``: ``d(r^T [w]x)/dw = [r]x`` (rows 0, 1), ``dt/dv = R``.
    """

    tilt: bool
    axes: tuple
    key_types: tuple = (POSE,)
    key_dims: tuple = (6,)

    @property
    def residual_dim(self) -> int:
        return 2 * self.tilt + len(self.axes)

    def evaluate(self, meas, cur, lin=None, jacobians=True):
        T = cur[0]
        parts = []
        if self.tilt:
            parts.append(T[:, 2, 0:2])
        if self.axes:
            parts.append(T[:, list(self.axes), 3])
        e = np.concatenate(parts, axis=1) - meas["z"]
        if not jacobians:
            return e, None
        L = T if lin is None else lin[0]
        n = len(L)
        rows = []
        if self.tilt:
            Hw = skew(L[:, 2, :3])[:, 0:2, :]
            rows.append(np.concatenate([Hw, np.zeros((n, 2, 3))], axis=2))
        if self.axes:
            Hv = L[:, :3, :3][:, list(self.axes), :]
            rows.append(np.concatenate([np.zeros((n, len(self.axes), 3)), Hv], axis=2))
        return e, [np.concatenate(rows, axis=1)]


@dataclass(frozen=True, eq=False)
class VectorPin:
    """Holds the unused components ``x[idx]`` of an embedded short vector at zero."""

    kind: str
    idx: tuple

    @property
    def key_types(self) -> tuple:
        return (self.kind,)

    @property
    def key_dims(self) -> tuple:
        return (KIND_DIM[self.kind],)

    @property
    def residual_dim(self) -> int:
        return len(self.idx)

    def evaluate(self, meas, cur, lin=None, jacobians=True):
        e = cur[0][:, list(self.idx)] - meas["z"]
        if not jacobians:
            return e, None
        J = np.eye(KIND_DIM[self.kind])[list(self.idx)]
        return e, [np.broadcast_to(J, (len(e),) + J.shape).copy()]


PIN_POSE2 = PosePin(True, (2,))
PIN_ROT3 = PosePin(False, (0, 1, 2))
PIN_ROT2 = PosePin(True, (0, 1, 2))
_VECTOR_PINS: dict[tuple, VectorPin] = {}


def vector_pin(kind: str, idx: tuple) -> VectorPin:
    pin = _VECTOR_PINS.get((kind, idx))
    if pin is None:
        pin = _VECTOR_PINS[(kind, idx)] = VectorPin(kind, idx)
    return pin


# ============================================================================ value types
@dataclass(frozen=True, eq=False)
class ValueSpec:
    """How one GTSAM value type lives in the core state (see the module docstring)."""

    name: str                 #: GTSAM's name (``Pose2``, ``Vector``, ...)
    dim: int                  #: the user type's tangent dimension
    kind: str                 #: core kind
    cols: tuple | None        #: core tangent columns of the user tangent (None: all, in order)
    pin: object | None        #: kernel holding the unused core directions
    native: bool              #: the core's GTSAM value type is the user's (no conversion)
    to_core: object           #: user value -> core value array
    from_core: object         #: core value array -> user value

    def col_index(self) -> np.ndarray:
        return np.arange(self.dim) if self.cols is None else np.asarray(self.cols)

    def read_core(self, values: gtsam.Values, key: int):
        """The user value of ``key`` from a gtsam.Values holding the core's types."""
        if self.kind == POSE:
            v = values.atPose3(key)
            return v if self.native else self.from_core(v.matrix())
        if self.kind == BIAS:
            v = values.atConstantBias(key)
            return v if self.native else self.from_core(np.asarray(v.vector()))
        v = values.atVector(key)
        return v if self.native else self.from_core(np.asarray(v))


def _pose2_to_core(p) -> np.ndarray:
    c, s = math.cos(p.theta()), math.sin(p.theta())
    return np.array([[c, -s, 0.0, p.x()], [s, c, 0.0, p.y()], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _rot2_to_core(r) -> np.ndarray:
    c, s = math.cos(r.theta()), math.sin(r.theta())
    return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _rot3_to_core(R) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R.matrix()
    return M


def _pad(v, n: int) -> np.ndarray:
    out = np.zeros(n)
    a = np.atleast_1d(np.asarray(v, dtype=float)).ravel()
    out[:len(a)] = a
    return out


SPEC_POSE3 = ValueSpec("Pose3", 6, POSE, None, None, True, lambda v: v.matrix(), lambda a: gtsam.Pose3(a))
SPEC_POINT3 = ValueSpec("Vector", 3, POINT, None, None, True, lambda v: np.asarray(v, float).reshape(3),
                    lambda a: np.array(a, dtype=float))
SPEC_BIAS = ValueSpec("ConstantBias", 6, BIAS, None, None, True, lambda v: np.asarray(v.vector(), float),
                  lambda a: gtsam.imuBias.ConstantBias(np.array(a[:3]), np.array(a[3:])))
SPEC_POSE2 = ValueSpec("Pose2", 3, POSE, (3, 4, 2), PIN_POSE2, False, _pose2_to_core,
                   lambda a: gtsam.Pose2(float(a[0, 3]), float(a[1, 3]), math.atan2(a[1, 0], a[0, 0])))
SPEC_ROT3 = ValueSpec("Rot3", 3, POSE, (0, 1, 2), PIN_ROT3, False, _rot3_to_core, lambda a: gtsam.Rot3(a[:3, :3]))
SPEC_ROT2 = ValueSpec("Rot2", 1, POSE, (2,), PIN_ROT2, False, _rot2_to_core,
                  lambda a: gtsam.Rot2.fromAngle(math.atan2(a[1, 0], a[0, 0])))
SPEC_DOUBLE = ValueSpec("Double", 1, POINT, (0,), vector_pin(POINT, (1, 2)), False, lambda v: _pad(v, 3),
                    lambda a: float(a[0]))
_VECTOR_SPECS: dict[int, ValueSpec] = {3: SPEC_POINT3}


def vector_spec(d: int) -> ValueSpec | None:
    spec = _VECTOR_SPECS.get(d)
    if spec is None and 1 <= d <= 6:
        kind = POINT if d <= 3 else BIAS
        n = KIND_DIM[kind]
        spec = ValueSpec("Vector", d, kind, tuple(range(d)), vector_pin(kind, tuple(range(d, n))), False,
                     lambda v, n=n: _pad(v, n), lambda a, d=d: np.array(a[:d], dtype=float))
        _VECTOR_SPECS[d] = spec
    return spec


_TRIES = {6: ("Pose3", "ConstantBias", "Vector"), 3: ("Vector", "Pose2", "Rot3"), 1: ("Double", "Rot2", "Vector")}
_AT = {"Pose3": "atPose3", "ConstantBias": "atConstantBias", "Vector": "atVector", "Pose2": "atPose2",
       "Rot3": "atRot3", "Double": "atDouble", "Rot2": "atRot2"}
_NAMED = {"Pose3": SPEC_POSE3, "ConstantBias": SPEC_BIAS, "Pose2": SPEC_POSE2, "Rot3": SPEC_ROT3,
          "Double": SPEC_DOUBLE, "Rot2": SPEC_ROT2}
_STORED_RE = re.compile(r"type stored in Values is (\S+)")

#: which stored types each typed accessor accepts
ACCESSOR_TYPES = {"Pose3": ("Pose3",), "Pose2": ("Pose2",), "Rot3": ("Rot3",), "Rot2": ("Rot2",),
                   "ConstantBias": ("ConstantBias",), "Double": ("Double",), "Vector": ("Vector",),
                   "Point3": ("Vector",), "Point2": ("Vector",)}
ACCESSOR_DIMS = {"Point3": 3, "Point2": 2}


def read_value(values: gtsam.Values, key: int, dim: int):
    """(spec, user value) of ``key`` in ``values``; ``TypeError`` naming the key for unsupported types."""
    last = None
    for name in _TRIES.get(dim, ("Vector",)):
        try:
            v = getattr(values, _AT[name])(key)
        except RuntimeError as exc:
            last = exc
            continue
        spec = vector_spec(len(np.atleast_1d(v))) if name == "Vector" else _NAMED[name]
        if spec is not None:
            return spec, v
    m = _STORED_RE.search(str(last)) if last is not None else None
    stored = m.group(1) if m else f"a value of dimension {dim}"
    raise TypeError(f"key {key_name(key)}: {stored} is not supported by fejgraph.FixedLagSmoother "
                    "(supported: Pose3, Pose2, Rot3, Rot2, Point3, Point2, Vector of dimension 1-6, Double, "
                    "imuBias.ConstantBias); use Variant.LOCK_BATCH to run GTSAM's own smoother")


