"""``FixedLagSmoother``: GTSAM's fixed-lag smoother API on fejgraph's FEJ sliding-window smoother.

A drop-in for ``gtsam.BatchFixedLagSmoother`` (and the call pattern of
``gtsam.IncrementalFixedLagSmoother``): change the constructor, keep the rest::

    smoother = fejgraph.FixedLagSmoother(lag)              # was gtsam.BatchFixedLagSmoother(lag)
    smoother.update(new_factors, new_values, new_timestamps)
    pose = smoother.calculateEstimatePose2(key)

What happens inside (``variant`` FEJ, STANDARD, FIXED or BATCH):

- ``update`` inserts the new values into a :class:`~fejgraph.smoother.SlidingWindowSmoother`,
  adds the new factors, removes ``factorsToRemove``, optimizes (Levenberg-Marquardt) and then
  marginalizes, all at once, every key whose timestamp is older than ``latest - lag``
  (GTSAM's rule: ``stamp < latest - lag``; keys are found before the optimization, as in GTSAM).
  BATCH never marginalizes.
- Factors become the project's batched kernels where one exists and the conversion is
  exact; every other ``NoiseModelFactor`` is kept native and linearized by GTSAM at the
  mixed FEJ point (:meth:`SlidingWindowSmoother.add_native_factor`). A user never has to
  know which:

  ========================================  =======================================================
  GTSAM factor                               inside
  ========================================  =======================================================
  ``GenericStereoFactor3D``                  ``StereoProjection`` kernel (same model, pixels), for
                                             a skew-free ``Cal3_S2Stereo`` and a Gaussian noise model
  ``GenericProjectionFactorCal3_S2``         ``MonoProjection`` kernel (normalized coordinates):
                                             ``z_n = K2^-1 (z - c)``, sqrt-information ``W K2`` with
                                             ``K2 = [[fx, s], [0, fy]]``; exact for every Cal3_S2 and
                                             every Gaussian noise model (the map is affine)
  ``BetweenFactorPose3``                     ``RelativePose`` kernel (the same residual ``Log(M^-1
                                             T1^-1 T2)`` and the same Jacobians, ``J_r^-1`` included)
  ``PriorFactorPose3``                       native: GTSAM's model exactly (its Jacobian is the
                                             identity, our ``PosePrior`` kernel's the exact
                                             ``J_r^-1``; they agree at first order, and a window
                                             holds one or two priors, so nothing is gained)
  robust or constrained noise models         native (robust: see the note below)
  anything else                              native
  ========================================  =======================================================

  ``GenericStereoFactor3D`` and ``GenericProjectionFactorCal3_S2`` do not expose their
  ``body_P_sensor`` (nor their cheirality flags) to Python. Each conversion is therefore
  checked when the factor arrives: the kernel's residual must equal the native factor's
  ``unwhitenedError`` at the current values (relative 1e-8) and the point must lie in front
  of the camera; otherwise the factor stays native (a ``body_P_sensor`` is then honoured,
  and a point behind the camera behaves as GTSAM's factor does).
- Robust noise models: the core's cost sums ``||whitenedError||^2`` over native factors,
  which for a robust model is ``w(r) r^2`` rather than GTSAM's loss ``2 rho(r)``, so the
  estimate differs from GTSAM's (the step is GTSAM's reweighted one). A one-line core fix
  (``2 * factor.error(values)``) is requested in issue 7; a test marks it.
- Value types: Pose3, Point3 (any 3-vector) and ``imuBias.ConstantBias`` are the core's own;
  Pose2, Rot3, Rot2, Point2, Double and vectors of 1-6 components are embedded in a core kind
  with an exact pinning factor on the unused directions (:mod:`fejgraph.kinds`: the table,
  and why the embedding changes neither estimates nor covariances). Native factors on
  embedded keys run through a ``gtsam.CustomFactor`` that converts the values and scatters
  the Jacobian columns (one Python callback per linearization: fine for Pose2 graphs, which
  are small). Other types (Unit3, NavState, calibrations, ...) raise ``TypeError`` naming
  the key.

Accessors mirror ``BatchFixedLagSmoother`` (``dir(gtsam.BatchFixedLagSmoother)`` in 4.3):
``calculateEstimate([keys])`` and the typed ``calculateEstimate{Pose2, Pose3, Point2, Point3,
Rot2, Rot3, ConstantBias, Vector, Double}(key)``; ``getFactors``, ``getLinearizationPoint``,
``getDelta``, ``getOrdering``, ``timestamps``, ``smootherLag``, ``setSmootherLag``, ``params``,
``equals``, ``print``; plus ``marginalCovariance(key)`` (as ``IncrementalFixedLagSmoother``).
Not mirrored: ``calculateEstimate{Cal3DS2, Cal3_S2, Matrix, NavState, SL4, Similarity2,
Similarity3}`` (no such values can be inserted). Their meaning here:

- ``getLinearizationPoint()``: where every Jacobian is evaluated: the first estimate of each
  key that has one (FEJ), the current estimate otherwise; ``getDelta()`` is the estimate's
  offset from it, so ``getLinearizationPoint().retract(getDelta()) == calculateEstimate()``,
  the relation GTSAM keeps for its locked keys. Hence
  ``gtsam.Marginals(getFactors(), getLinearizationPoint())`` reproduces
  ``marginalCovariance`` (the residual ``b`` differs, the information does not).
  STANDARD: the current estimate, delta zero.
- ``getFactors()``: the active factors in GTSAM's slot layout (holes are ``None``; freed slots
  are reused first-in first-out, as GTSAM does), the user's own factor objects, and each
  marginal prior as a ``gtsam.LinearContainerFactor`` at the prior's linearization point (its
  error at any values equals the prior's). Indices into it are what ``factorsToRemove`` takes.
- ``timestamps()``: a ``dict`` key -> stamp, as GTSAM's Python binding returns.
- The result of ``update``: :class:`FixedLagSmootherResult` with GTSAM's getters and
  attributes. ``error`` is GTSAM's ``0.5 * sum ||whitened error||^2`` after optimization
  (after a marginalization it lacks the constant part of the marginal prior, the residual
  no variable explains, which GTSAM's marginal factor keeps: a core change to
  ``fejgraph.prior.eliminate`` is requested in issue 7; estimates are unaffected);
  ``linearVariables`` counts the active keys with a first estimate (GTSAM: the keys whose
  linearization point is fixed), ``nonlinearVariables`` the others; ``intermediateSteps``
  equals ``iterations``, a lower bound (the core does not report its rejected LM trials).

Parameters: a ``gtsam.LevenbergMarquardtParams`` maps ``maxIterations``, ``relativeErrorTol``,
``absoluteErrorTol`` (times 2: GTSAM's error is half our cost), ``lambdaInitial`` and
``lambdaFactor`` onto :class:`~fejgraph.smoother.SmootherParams`; the damping differs (ours
is ``lambda diag(H)``, GTSAM's default ``lambda I``), so ``lambdaUpperBound`` is not mapped.

Variants (one constructor argument): ``Variant.FEJ`` (default), ``STANDARD``, ``FIXED``,
``BATCH`` (never marginalizes) run on the core; ``Variant.LOCK_BATCH`` (alias ``"lock"``)
delegates every call to ``gtsam.BatchFixedLagSmoother`` itself and ``LOCK_INCREMENTAL`` to
``gtsam.IncrementalFixedLagSmoother`` (params: ``gtsam.ISAM2Params``), so the same user code
compares them. The LOCK variants get the same input checks and typed errors, and a
``marginalCovariance`` (Batch: :func:`~fejgraph.gtsam_smoothers.batch_fixed_lag_covariance`).

Errors (each names the key): a factor on a key with no value -> :class:`UnknownKeyError`
(:class:`MarginalizedKeyError` when the key was marginalized); a new key without a timestamp
-> :class:`MissingTimestampError`; a key inserted again -> :class:`DuplicateKeyError` (while
active) or :class:`MarginalizedKeyError` (after it left the window: keys are never reused);
a timestamp for a key that is neither new nor active -> :class:`UnknownKeyError`. These are
checked before anything changes. Errors raised later (e.g. an under-constrained
marginalization) leave the smoother as the core leaves it.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import gtsam
import numpy as np

from custom_factors.kernels import MonoProjection, RelativePose, StereoProjection
from fejgraph.errors import (DuplicateKeyError, MarginalizedKeyError, MissingTimestampError, TimestampError,
                             UnknownKeyError, key_name)
from fejgraph.gtsam_smoothers import batch_fixed_lag_covariance, gtsam_errors
from fejgraph.kinds import (ACCESSOR_DIMS, ACCESSOR_TYPES, SPEC_POINT3, SPEC_POSE3, ValueSpec, read_value)
from fejgraph.smoother import SlidingWindowSmoother, SmootherParams
from fejgraph.state import KIND_DIM
from fejgraph.variants import Variant

__all__ = ["FixedLagSmoother", "FixedLagSmootherResult", "smoother_params_from_lm"]

# Captured at import: tests replace gtsam.BatchFixedLagSmoother by FixedLagSmoother, and the
# LOCK variants must still reach GTSAM's own classes.
_GTSAM_BATCH = gtsam.BatchFixedLagSmoother
_GTSAM_INCREMENTAL = gtsam.IncrementalFixedLagSmoother


# ============================================================================ result
@dataclass
class FixedLagSmootherResult:
    """What ``update`` returns: GTSAM's ``FixedLagSmootherResult`` getters, plus attributes."""

    iterations: int = 0
    intermediateSteps: int = 0
    nonlinearVariables: int = 0
    linearVariables: int = 0
    error: float = 0.0
    marginalizedKeys: tuple = ()          #: keys marginalized by this update
    marginalFactorIndices: tuple = ()     #: slots of the new marginal priors in getFactors()
    deletedFactorIndices: tuple = ()      #: slots freed by this update (marginalized or removed)
    wall_ms: float = 0.0                  #: optimization plus marginalization

    def getIterations(self) -> int:
        return self.iterations

    def getIntermediateSteps(self) -> int:
        return self.intermediateSteps

    def getNonlinearVariables(self) -> int:
        return self.nonlinearVariables

    def getLinearVariables(self) -> int:
        return self.linearVariables

    def getError(self) -> float:
        return self.error

    def getMarginalFactorIndices(self) -> list:
        return list(self.marginalFactorIndices)

    def getDeletedFactorIndices(self) -> list:
        return list(self.deletedFactorIndices)

    def print(self, s: str = "") -> None:  # noqa: A003 - GTSAM's name
        print(f"{s}FixedLagSmootherResult(iterations={self.iterations}, error={self.error:.6g}, "
              f"nonlinearVariables={self.nonlinearVariables}, linearVariables={self.linearVariables})")


def _wrap_gtsam_result(res, ms: float, marginalized=()) -> FixedLagSmootherResult:
    return FixedLagSmootherResult(int(res.getIterations()), int(res.getIntermediateSteps()),
                                  int(res.getNonlinearVariables()), int(res.getLinearVariables()),
                                  float(res.getError()), tuple(marginalized), wall_ms=ms)


# ============================================================================ parameters
def smoother_params_from_lm(lm: gtsam.LevenbergMarquardtParams) -> SmootherParams:
    """Map GTSAM's LM parameters onto the core's (see the module docstring)."""
    return SmootherParams(max_iterations=int(lm.getMaxIterations()), lambda_initial=float(lm.getlambdaInitial()),
                          lambda_factor=float(lm.getlambdaFactor()), relative_tol=float(lm.getRelativeErrorTol()),
                          absolute_tol=2.0 * float(lm.getAbsoluteErrorTol()))


def _lm_from_smoother_params(p: SmootherParams) -> gtsam.LevenbergMarquardtParams:
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(int(p.max_iterations))
    lm.setlambdaInitial(float(p.lambda_initial))
    lm.setlambdaFactor(float(p.lambda_factor))
    lm.setRelativeErrorTol(float(p.relative_tol))
    lm.setAbsoluteErrorTol(0.5 * float(p.absolute_tol))
    return lm


def _parse_variant(variant) -> Variant:
    if isinstance(variant, Variant):
        return variant
    if isinstance(variant, str) and variant.strip().lower() == "lock":
        return Variant.LOCK_BATCH
    return Variant.parse(variant)


# ============================================================================ factor conversion
_CACHE_MAX = 4096


def _gaussian_sqrt_info(model, cache: dict):
    """Square-root information of a plain Gaussian noise model (cached per model object), else None."""
    hit = cache.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    if len(cache) > _CACHE_MAX:
        cache.clear()
    W = None
    if isinstance(model, gtsam.noiseModel.Gaussian) and not model.isConstrained():
        W = np.asarray(model.R(), dtype=float)
    cache[id(model)] = (model, W)
    return W


class _Batch:
    """Rows of one kernel collected during an update: factors, keys, measurements, sqrt info."""

    __slots__ = ("kernel", "factors", "keys", "meas", "W", "probe")

    def __init__(self, kernel, probe):
        self.kernel, self.probe = kernel, probe
        self.factors, self.keys, self.meas, self.W = [], [], [], []


def _embedded_native(native, keys: tuple, specs: tuple) -> gtsam.CustomFactor:
    """A CustomFactor on the core's value types that evaluates ``native`` on the user's types.

    Residual ``native.whitenedError`` at the converted values; Jacobian: ``native.linearize``'s
    (whitened) columns scattered into the core tangent columns of each key. A robust model is
    kept as the wrapper's (``Robust(mEstimator, Unit)`` around the Gaussian part).
    """
    dim = int(native.dim())
    model = native.noiseModel()
    if isinstance(model, gtsam.noiseModel.Robust):
        inner = native.cloneWithNewNoiseModel(model.noise())
        noise = gtsam.noiseModel.Robust.Create(model.robust(), gtsam.noiseModel.Unit.Create(dim))
    else:
        inner, noise = native, gtsam.noiseModel.Unit.Create(dim)
    cuts = np.cumsum([0] + [s.dim for s in specs])
    core_dims = [KIND_DIM[s.kind] for s in specs]
    cols = [s.col_index() for s in specs]

    def error_function(this, values, H):
        v = gtsam.Values()
        for k, s in zip(keys, specs):
            v.insert(k, s.read_core(values, k))
        if H is None:
            return inner.whitenedError(v)
        A, b = inner.linearize(v).jacobian()
        for i in range(len(keys)):
            full = np.zeros((dim, core_dims[i]))
            full[:, cols[i]] = A[:, cuts[i]:cuts[i + 1]]
            H[i] = full
        return -b

    return gtsam.CustomFactor(noise, list(keys), error_function)


def _prior_container(prior, specs: dict) -> gtsam.LinearContainerFactor:
    """A marginal prior ``b + A (x (-) x_hat)`` as a LinearContainerFactor on the user's types.

    The JacobianFactor comes from linearizing a constant CustomFactor at ``x_hat`` (the Python
    ``JacobianFactor`` constructors take at most three keys). Pinned columns are dropped; rows
    are all kept (a row with zero ``A`` carries a constant part of the error).
    """
    keys, blocks = [], []
    lin = gtsam.Values()
    for key, sl in zip(prior.keys, prior.column_slices()):
        spec = specs[key]
        blocks.append(prior.A[:, sl.start + spec.col_index()])
        keys.append(int(key))
        lin.insert(int(key), spec.from_core(prior.lin_point[key]))
    A, b = np.hstack(blocks), prior.b      # rows left zero by dropped pin columns are harmless
    cuts = np.cumsum([0] + [blk.shape[1] for blk in blocks])
    parts = [np.ascontiguousarray(A[:, cuts[i]:cuts[i + 1]]) for i in range(len(keys))]

    def error_function(this, values, H):
        if H is not None:
            for i, P in enumerate(parts):
                H[i] = P
        return b

    jf = gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(b)), keys, error_function).linearize(lin)
    return gtsam.LinearContainerFactor(jf, lin)


def _as_factor_list(newFactors) -> list:
    if newFactors is None:
        return []
    if isinstance(newFactors, gtsam.NonlinearFactorGraph):
        out = []
        for i in range(newFactors.size()):
            f = newFactors.at(i)
            if f is not None:
                out.append(f)
        return out
    return [f for f in newFactors if f is not None]


def _as_stamps(timestamps) -> dict:
    if timestamps is None:
        return {}
    items = timestamps.items() if hasattr(timestamps, "items") else timestamps
    out = {}
    for k, t in items:
        t = float(t)
        if not math.isfinite(t):
            raise TimestampError(f"timestamp of key {key_name(int(k))} is not finite: {t}")
        out[int(k)] = t
    return out


# ============================================================================ the smoother
class FixedLagSmoother:
    """GTSAM's fixed-lag smoother API with FEJ marginalization (see the module docstring).

    ``FixedLagSmoother(smootherLag=0.0, params=None, variant=Variant.FEJ)``; ``params`` a
    ``gtsam.LevenbergMarquardtParams`` (GTSAM's defaults when None), a
    :class:`~fejgraph.smoother.SmootherParams`, or for LOCK_INCREMENTAL a ``gtsam.ISAM2Params``.
    """

    def __init__(self, smootherLag: float = 0.0, params=None, variant=Variant.FEJ):
        self._variant = _parse_variant(variant)
        self._lag = float(smootherLag)
        self._isam2_params = None
        if isinstance(params, SmootherParams):
            self._sp, self._lm = params, _lm_from_smoother_params(params)
        elif isinstance(params, gtsam.ISAM2Params):
            if self._variant is not Variant.LOCK_INCREMENTAL:
                raise TypeError("gtsam.ISAM2Params only apply to Variant.LOCK_INCREMENTAL; "
                                "give gtsam.LevenbergMarquardtParams or SmootherParams")
            self._isam2_params = params
            self._lm = gtsam.LevenbergMarquardtParams()
            self._sp = smoother_params_from_lm(self._lm)
        elif params is None or isinstance(params, gtsam.LevenbergMarquardtParams):
            self._lm = params if params is not None else gtsam.LevenbergMarquardtParams()
            self._sp = smoother_params_from_lm(self._lm)
        else:
            raise TypeError(f"params must be gtsam.LevenbergMarquardtParams or SmootherParams, got {type(params).__name__}")

        self._stamps: dict[int, float] = {}
        self._ever: set[int] = set()
        self._marginalized: set[int] = set()
        self._inner = None
        if self._variant is Variant.LOCK_BATCH:
            self._inner = _GTSAM_BATCH(self._lag, self._lm)
            return
        if self._variant is Variant.LOCK_INCREMENTAL:
            self._inner = (_GTSAM_INCREMENTAL(self._lag, self._isam2_params) if self._isam2_params is not None
                           else _GTSAM_INCREMENTAL(self._lag))
            return
        self._sm = SlidingWindowSmoother(self._variant, self._sp)
        self._specs: dict[int, ValueSpec] = {}
        # factor slots, GTSAM's layout: entry (user_factor, where, ref) or None; FIFO free list
        self._slots: list = []
        self._free: deque = deque()
        self._group_rows: dict[int, np.ndarray] = {}   # gid -> slot of each row (-1: pin)
        self._native_slot: dict[int, int] = {}         # id(core native factor) -> slot
        self._prior_slot: dict[int, int] = {}          # id(LinearPrior) -> slot
        self._containers: dict[int, object] = {}       # id(LinearPrior) -> LinearContainerFactor
        self._sqrt_info_cache: dict = {}
        self._calib_cache: dict = {}
        self._kernels: dict = {}
        self._mono = MonoProjection()
        self._relpose = RelativePose()

    # ------------------------------------------------------------------ basics
    @property
    def variant(self) -> Variant:
        return self._variant

    @property
    def is_lock(self) -> bool:
        return self._inner is not None

    @property
    def smoother(self):
        """The underlying :class:`SlidingWindowSmoother` (or GTSAM smoother for the LOCK variants)."""
        return self._inner if self.is_lock else self._sm

    def smootherLag(self) -> float:
        return self._inner.smootherLag() if self.is_lock else self._lag

    def setSmootherLag(self, smootherLag: float) -> None:
        self._lag = float(smootherLag)
        if self.is_lock:
            self._inner.setSmootherLag(self._lag)

    def params(self):
        """The LM parameters (GTSAM's type); the core's are :attr:`smoother_params`."""
        if self._variant is Variant.LOCK_INCREMENTAL:
            return self._inner.params()
        return self._lm

    @property
    def smoother_params(self) -> SmootherParams:
        return self._sp

    def timestamps(self) -> dict:
        if self.is_lock:
            return dict(self._inner.timestamps())
        return dict(self._stamps)

    def _active(self, key: int) -> bool:
        return key in self._stamps

    def __repr__(self) -> str:
        return (f"FixedLagSmoother(variant={self._variant.value}, lag={self.smootherLag()}, "
                f"{len(self.timestamps())} keys)")

    def print(self, s: str = "") -> None:  # noqa: A003 - GTSAM's name
        n = len(self.timestamps())
        nf = (sum(1 for e in self._slots if e is not None) if not self.is_lock
              else self._inner.getFactors().nrFactors())
        print(f"{s}FixedLagSmoother(variant={self._variant.value}, lag={self.smootherLag()}, {n} keys, {nf} factors)")

    def equals(self, other, tol: float = 1e-9) -> bool:
        if not isinstance(other, FixedLagSmoother) or other.variant is not self.variant:
            return False
        if abs(other.smootherLag() - self.smootherLag()) > tol or other.timestamps() != self.timestamps():
            return False
        return self.calculateEstimate().equals(other.calculateEstimate(), tol)

    # ------------------------------------------------------------------ update
    def update(self, newFactors=None, newTheta=None, timestamps=None, factorsToRemove=()):
        """Add factors and values, re-stamp keys, optimize, marginalize keys older than the lag."""
        factors = _as_factor_list(newFactors)
        theta = newTheta if newTheta is not None else gtsam.Values()
        stamps = _as_stamps(timestamps)
        remove = [int(i) for i in factorsToRemove]
        new_keys = [int(k) for k in theta.keys()]
        self._validate(factors, new_keys, stamps, remove)
        if self.is_lock:
            return self._update_lock(factors, theta, stamps, remove, new_keys)
        return self._update_core(factors, theta, stamps, remove, new_keys)

    def _validate(self, factors, new_keys, stamps, remove) -> None:
        new = set(new_keys)
        for k in new_keys:
            if self._active(k):
                raise DuplicateKeyError(f"key {key_name(k)} is already in the smoother; a key is inserted once "
                                        "(give it a new timestamp to keep it in the window)")
            if k in self._ever:
                raise MarginalizedKeyError(f"key {key_name(k)} was marginalized out of the window and cannot be "
                                           "inserted again; use a new key")
            if k not in stamps:
                raise MissingTimestampError(f"new key {key_name(k)} has no timestamp; every new key needs one "
                                            f"(timestamps[{key_name(k)}] = t)")
        for k in stamps:
            if k not in new and not self._active(k):
                if k in self._ever:
                    raise MarginalizedKeyError(f"timestamp for key {key_name(k)}, which was already marginalized")
                raise UnknownKeyError(f"timestamp for key {key_name(k)}, which has no value in the smoother "
                                      "(insert it in newTheta in the same update)")
        for i, f in enumerate(factors):
            if not isinstance(f, gtsam.NonlinearFactor):
                raise TypeError(f"new factor {i} is a {type(f).__name__}, not a gtsam.NonlinearFactor")
            for k in f.keys():
                k = int(k)
                if k in new or self._active(k):
                    continue
                if k in self._ever:
                    raise MarginalizedKeyError(f"new factor {i} ({type(f).__name__}) is on key {key_name(k)}, "
                                               "which was already marginalized")
                raise UnknownKeyError(f"new factor {i} ({type(f).__name__}) is on key {key_name(k)}, which has "
                                      "no value (insert it in newTheta in the same update)")
            if not self.is_lock and not isinstance(f, gtsam.NoiseModelFactor):
                raise TypeError(f"new factor {i} is a {type(f).__name__}; FixedLagSmoother takes "
                                "gtsam.NoiseModelFactor (and CustomFactor) only")
        n_slots = len(self._slots) if not self.is_lock else self._inner.getFactors().size()
        for i in remove:
            if not 0 <= i < n_slots:
                raise IndexError(f"factorsToRemove: index {i} is not a factor slot (0..{n_slots - 1})")

    # --- LOCK: GTSAM's own smoothers
    def _update_lock(self, factors, theta, stamps, remove, new_keys):
        graph = gtsam.NonlinearFactorGraph()
        for f in factors:
            graph.push_back(f)
        with gtsam_errors():
            t0 = time.perf_counter()
            res = self._inner.update(graph, theta, stamps, remove)
            ms = (time.perf_counter() - t0) * 1e3
        self._ever.update(new_keys)
        before = set(self._stamps) | set(new_keys)
        self._stamps = dict(self._inner.timestamps())
        gone = before - set(self._stamps)
        self._marginalized |= gone
        return _wrap_gtsam_result(res, ms, tuple(sorted(gone)))

    # --- FEJ / STANDARD / FIXED / BATCH on the core
    def _update_core(self, factors, theta, stamps, remove, new_keys):
        sm = self._sm
        # values (types first: a TypeError must leave the smoother unchanged)
        if new_keys:
            dims = theta.dims()
            read = [(k,) + read_value(theta, k, int(dims[k])) for k in new_keys]
            arrays = []
            for k, spec, v in read:
                a = spec.to_core(v)
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"value of key {key_name(k)} is not finite")
                arrays.append(a)
            pins: dict[int, list] = {}
            for (k, spec, _), a in zip(read, arrays):
                sm.insert(k, a)
                self._specs[k] = spec
                if spec.pin is not None:
                    pins.setdefault(id(spec.pin), [spec.pin, []])[1].append(k)
            for pin, keys in pins.values():
                self._add_rows(pin, np.asarray(keys, np.int64)[:, None],
                               {"z": np.zeros((len(keys), pin.residual_dim))}, 1.0, [-1] * len(keys))
            self._ever.update(new_keys)
        self._stamps.update(stamps)

        self._add_user_factors(factors)
        deleted = self._remove_slots(remove) if remove else []

        marg: list[int] = []
        if self._variant is not Variant.BATCH and self._stamps and math.isfinite(self._lag):
            cut = max(self._stamps.values()) - self._lag
            marg = [k for k, t in self._stamps.items() if t < cut]

        t0 = time.perf_counter()
        opt = sm.optimize() if sm.num_factors() else None
        new_prior_slots: list[int] = []
        if marg:
            d, new_prior_slots = self._marginalize(marg)
            deleted += d
        ms = (time.perf_counter() - t0) * 1e3
        n_fe = sum(1 for k in self._stamps if sm.state.first_estimate_exists(k))
        return FixedLagSmootherResult(
            iterations=opt.iterations if opt else 0, intermediateSteps=opt.iterations if opt else 0,
            nonlinearVariables=len(self._stamps) - n_fe, linearVariables=n_fe,
            error=0.5 * opt.error_after if opt else 0.0, marginalizedKeys=tuple(marg),
            marginalFactorIndices=tuple(new_prior_slots), deletedFactorIndices=tuple(deleted), wall_ms=ms)

    # ------------------------------------------------------------------ factor slots
    def _new_slot(self, entry) -> int:
        if self._free:
            i = self._free.popleft()
            self._slots[i] = entry
        else:
            i = len(self._slots)
            self._slots.append(entry)
        return i

    def _free_slot(self, i: int) -> None:
        self._slots[i] = None
        self._free.append(i)

    def _add_rows(self, kernel, keys, meas, sigma, slots) -> None:
        self._sm.add_factors(kernel, keys, meas, sigma)
        gid = id(kernel)
        old = self._group_rows.get(gid)
        s = np.asarray(slots, np.int64)
        self._group_rows[gid] = s if old is None else np.concatenate([old, s])

    def _kernel(self, key, make):
        k = self._kernels.get(key)
        if k is None:
            k = self._kernels[key] = make()
        return k

    def _add_user_factors(self, factors) -> None:
        sm, specs = self._sm, self._specs
        batches: dict[int, _Batch] = {}
        for f in factors:
            if not self._try_convert(f, batches):
                self._add_native(f)
        if not batches:
            return
        # check every conversion against the native factor at the current values
        probe_keys = sorted({k for b in batches.values() for ks in b.keys for k in ks})
        probe = sm.state.gtsam_values(probe_keys)
        st = sm.state
        for b in batches.values():
            keys = np.asarray(b.keys, np.int64)
            meas = {"z": np.asarray(b.meas)} if b.kernel is not self._relpose else {"T": np.asarray(b.meas)}
            cur = tuple(st.gather(kind, st.slots(keys[:, j])) for j, kind in enumerate(b.kernel.key_types))
            ok = np.ones(len(keys), bool)
            if hasattr(b.kernel, "camera_points"):
                with np.errstate(all="ignore"):
                    ok &= b.kernel.camera_points(cur)[:, 2] > 1e-6
            with np.errstate(all="ignore"):
                e, _ = b.kernel.evaluate(meas, cur, None, jacobians=False)
            for i, f in enumerate(b.factors):
                if ok[i]:
                    ok[i] = b.probe(f, e[i], probe)
            slots = [self._new_slot((f, "group", id(b.kernel))) if ok[i] else -1 for i, f in enumerate(b.factors)]
            if ok.any():
                W = np.stack([w for w, g in zip(b.W, ok) if g])
                self._add_rows(b.kernel, keys[ok], {k: v[ok] for k, v in meas.items()}, W,
                               [s for s in slots if s >= 0])
            for i in np.nonzero(~ok)[0]:
                self._add_native(b.factors[i])

    def _try_convert(self, f, batches) -> bool:
        """Queue ``f`` for a kernel if its type has one and the model fits; False to keep it native."""
        t = type(f)
        specs = self._specs
        if t is gtsam.GenericStereoFactor3D:
            keys = f.keys()
            if specs[keys[0]] is not SPEC_POSE3 or specs[keys[1]] is not SPEC_POINT3:
                return False
            W = _gaussian_sqrt_info(f.noiseModel(), self._sqrt_info_cache)
            if W is None or W.shape != (3, 3):
                return False
            K = f.calibration()
            fx, fy, s, px, py, base = self._calibration(K)
            if s != 0.0:
                return False
            z = np.asarray(f.measured().vector(), float)
            if not z[0] - z[1] > 0.0:   # zero/negative disparity: the kernel rejects it, GTSAM takes it
                return False
            kernel = self._kernel(("stereo", fx, fy, px, py, base), lambda: StereoProjection(fx, fy, px, py, base))
            b = batches.get(id(kernel))
            if b is None:
                b = batches[id(kernel)] = _Batch(kernel, _probe_pixels)
            b.factors.append(f)
            b.keys.append((keys[0], keys[1]))
            b.meas.append(z)
            b.W.append(W)
            return True
        if t is gtsam.GenericProjectionFactorCal3_S2:
            keys = f.keys()
            if specs[keys[0]] is not SPEC_POSE3 or specs[keys[1]] is not SPEC_POINT3:
                return False
            W = _gaussian_sqrt_info(f.noiseModel(), self._sqrt_info_cache)
            if W is None or W.shape != (2, 2):
                return False
            fx, fy, s, px, py = self._calibration(f.calibration())
            K2 = np.array([[fx, s], [0.0, fy]])
            z = np.linalg.solve(K2, np.asarray(f.measured(), float) - (px, py))
            b = batches.get(id(self._mono))
            if b is None:
                b = batches[id(self._mono)] = _Batch(self._mono, _probe_mono)
            b.factors.append(f)
            b.keys.append((keys[0], keys[1]))
            b.meas.append(z)
            b.W.append(W @ K2)
            return True
        if t is gtsam.BetweenFactorPose3:
            keys = f.keys()
            if specs[keys[0]] is not SPEC_POSE3 or specs[keys[1]] is not SPEC_POSE3:
                return False
            W = _gaussian_sqrt_info(f.noiseModel(), self._sqrt_info_cache)
            if W is None:
                return False
            b = batches.get(id(self._relpose))
            if b is None:
                b = batches[id(self._relpose)] = _Batch(self._relpose, _probe_pose)
            b.factors.append(f)
            b.keys.append((keys[0], keys[1]))
            b.meas.append(f.measured().matrix())
            b.W.append(W)
            return True
        return False

    def _calibration(self, K) -> tuple:
        hit = self._calib_cache.get(id(K))
        if hit is not None and hit[0] is K:
            return hit[1]
        if len(self._calib_cache) > _CACHE_MAX:
            self._calib_cache.clear()
        vals = tuple(float(x) for x in K.vector())
        self._calib_cache[id(K)] = (K, vals)
        return vals

    def _add_native(self, f) -> None:
        keys = tuple(int(k) for k in f.keys())
        specs = tuple(self._specs[k] for k in keys)
        core = f if all(s.native for s in specs) else _embedded_native(f, keys, specs)
        self._sm.add_native_factor(core)
        self._native_slot[id(core)] = self._new_slot((f, "native", core))

    # ------------------------------------------------------------------ removal and marginalization
    def _remove_slots(self, remove) -> list[int]:
        sm = self._sm
        rm = {i for i in remove if self._slots[i] is not None}
        if not rm:
            return []
        rm_arr = np.fromiter(rm, np.int64)
        masks = {}
        for gid, rows in self._group_rows.items():
            m = np.isin(rows, rm_arr) & (rows >= 0)
            if m.any():
                masks[id(sm.groups[gid].keys)] = m
                self._group_rows[gid] = rows[~m]
        drop_native = {id(self._slots[i][2]) for i in rm if self._slots[i][1] == "native"}
        drop_prior = {id(self._slots[i][2]) for i in rm if self._slots[i][1] == "prior"}
        if drop_native:
            sm.native = [nf for nf in sm.native if id(nf[0]) not in drop_native]
            for d in drop_native:
                self._native_slot.pop(d, None)
        if drop_prior:
            sm.priors = [p for p in sm.priors if id(p) not in drop_prior]
            for d in drop_prior:
                self._prior_slot.pop(d, None)
                self._containers.pop(d, None)
        # remove_factors drops the kernel rows and resets the core's caches (also for the lists above)
        sm.remove_factors(lambda K: masks.get(id(K), np.zeros(len(K), bool)))
        for i in sorted(rm):
            self._free_slot(i)
        return sorted(rm)

    def _marginalize(self, keys_M: list[int]) -> tuple[list[int], list[int]]:
        sm = self._sm
        touch = sm.factors_touching(keys_M)
        sm.marginalize(keys_M)
        deleted = []
        for gid, mask in touch["groups"].items():
            if mask.any():
                rows = self._group_rows[gid]
                deleted.extend(int(s) for s in rows[mask] if s >= 0)
                self._group_rows[gid] = rows[~mask]
        alive_native = {id(nf[0]) for nf in sm.native}
        for cid in [c for c in self._native_slot if c not in alive_native]:
            deleted.append(self._native_slot.pop(cid))
        alive_prior = {id(p): p for p in sm.priors}
        for pid in [p for p in self._prior_slot if p not in alive_prior]:
            deleted.append(self._prior_slot.pop(pid))
            self._containers.pop(pid, None)
        deleted.sort()
        for i in deleted:
            self._free_slot(i)
        new_slots = []
        for pid, p in alive_prior.items():
            if pid not in self._prior_slot:
                s = self._new_slot((None, "prior", p))
                self._prior_slot[pid] = s
                new_slots.append(s)
        for k in keys_M:
            self._stamps.pop(k, None)
            self._specs.pop(k, None)
        self._marginalized.update(keys_M)
        return deleted, new_slots

    # ------------------------------------------------------------------ queries
    def _check_key(self, key: int) -> None:
        if not self._active(key):
            if key in self._ever:
                raise MarginalizedKeyError(f"key {key_name(key)} was marginalized out of the window")
            raise UnknownKeyError(f"key {key_name(key)} has no value in the smoother")

    def _value(self, key: int, mixed: bool = False):
        spec = self._specs[key]
        arr = None
        if mixed:
            arr = self._sm.state.first_estimate(key)
        if arr is None:
            arr = self._sm.state.value(key)
        return spec.from_core(arr)

    def _values(self, keys, mixed: bool = False) -> gtsam.Values:
        out = gtsam.Values()
        for k in keys:
            out.insert(int(k), self._value(int(k), mixed))
        return out

    def calculateEstimate(self, keys=None):
        """All active values as a gtsam.Values; ``keys`` a sequence: those; an int: that key's typed value."""
        if self.is_lock:
            with gtsam_errors():
                if keys is None:
                    return self._inner.calculateEstimate()
                if isinstance(keys, (int, np.integer)):
                    self._check_key(int(keys))
                    return _typed_from_values(self._inner.calculateEstimate([int(keys)]), int(keys))
                return self._inner.calculateEstimate([int(k) for k in keys])
        if keys is None:
            return self._values(self._specs)
        if isinstance(keys, (int, np.integer)):
            self._check_key(int(keys))
            return self._value(int(keys))
        keys = [int(k) for k in keys]
        for k in keys:
            self._check_key(k)
        return self._values(keys)

    def _typed(self, key: int, accessor: str):
        key = int(key)
        if self.is_lock:
            self._check_key(key)
            with gtsam_errors():
                return getattr(self._inner, f"calculateEstimate{accessor}")(key)
        self._check_key(key)
        spec = self._specs[key]
        want = ACCESSOR_DIMS.get(accessor)
        if spec.name not in ACCESSOR_TYPES[accessor] or (want is not None and spec.dim != want):
            raise TypeError(f"key {key_name(key)} holds a {spec.name}{spec.dim if spec.name == 'Vector' else ''}, "
                            f"not a {accessor}")
        return self._value(key)

    def calculateEstimatePose3(self, key):
        return self._typed(key, "Pose3")

    def calculateEstimatePose2(self, key):
        return self._typed(key, "Pose2")

    def calculateEstimatePoint3(self, key):
        return self._typed(key, "Point3")

    def calculateEstimatePoint2(self, key):
        return self._typed(key, "Point2")

    def calculateEstimateRot3(self, key):
        return self._typed(key, "Rot3")

    def calculateEstimateRot2(self, key):
        return self._typed(key, "Rot2")

    def calculateEstimateConstantBias(self, key):
        return self._typed(key, "ConstantBias")

    def calculateEstimateVector(self, key):
        return self._typed(key, "Vector")

    def calculateEstimateDouble(self, key):
        return self._typed(key, "Double")

    def first_estimate(self, key):
        """The first estimate of ``key`` in its own type, or None (FEJ only; None for the LOCK variants)."""
        if self.is_lock:
            return None
        self._check_key(int(key))
        arr = self._sm.state.first_estimate(int(key))
        return None if arr is None else self._specs[int(key)].from_core(arr)

    def marginalCovariance(self, key) -> np.ndarray:
        """Marginal covariance of ``key`` in its type's chart at the estimate (Pose2: x, y, theta)."""
        key = int(key)
        self._check_key(key)
        if self._variant is Variant.LOCK_BATCH:
            return batch_fixed_lag_covariance(self._inner, key)
        if self._variant is Variant.LOCK_INCREMENTAL:
            with gtsam_errors():
                C = np.asarray(self._inner.marginalCovariance(key))
            return 0.5 * (C + C.T)
        C = self._sm.covariance(key)
        idx = self._specs[key].col_index()
        return C[np.ix_(idx, idx)]

    def getLinearizationPoint(self) -> gtsam.Values:
        """Where the Jacobians are evaluated: first estimates where they exist (FEJ), else the estimate."""
        if self.is_lock:
            return self._inner.getLinearizationPoint()
        return self._values(self._specs, mixed=self._sm.fej)

    def getDelta(self) -> gtsam.VectorValues:
        """``calculateEstimate() (-) getLinearizationPoint()`` per key (zero for keys without a first estimate)."""
        if self.is_lock:
            return self._inner.getDelta()
        out = gtsam.VectorValues()
        for k, spec in self._specs.items():
            fe = self._sm.state.first_estimate(k) if self._sm.fej else None
            if fe is None:
                out.insert(k, np.zeros(spec.dim))
                continue
            lin, est = spec.from_core(fe), spec.from_core(self._sm.state.value(k))
            if isinstance(lin, np.ndarray):
                d = est - lin
            elif isinstance(lin, float):
                d = np.array([est - lin])
            else:
                d = np.asarray(lin.localCoordinates(est), float)
            out.insert(k, np.atleast_1d(d))
        return out

    def getOrdering(self) -> gtsam.Ordering:
        """The active keys in insertion order (the core orders its own columns, landmarks last)."""
        if self.is_lock:
            if hasattr(self._inner, "getOrdering"):
                return self._inner.getOrdering()
            keys = sorted(self._stamps)
        else:
            keys = list(self._specs)
        o = gtsam.Ordering()
        for k in keys:
            o.push_back(k)
        return o

    def getFactors(self) -> gtsam.NonlinearFactorGraph:
        """The active factors in slot order (holes are None), marginal priors as LinearContainerFactor."""
        if self.is_lock:
            return self._inner.getFactors()
        g = gtsam.NonlinearFactorGraph()
        g.resize(len(self._slots))
        for i, entry in enumerate(self._slots):
            if entry is None:
                continue
            f, where, ref = entry
            if where == "prior":
                f = self._containers.get(id(ref))
                if f is None:
                    f = self._containers[id(ref)] = _prior_container(ref, self._specs)
            g.replace(i, f)
        return g

    def __getattr__(self, name):
        # LOCK: anything else GTSAM's smoother offers (calculateEstimateNavState, getISAM2, ...)
        inner = self.__dict__.get("_inner")
        if inner is not None and not name.startswith("_"):
            return getattr(inner, name)
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")


def _typed_from_values(values: gtsam.Values, key: int):
    dims = values.dims()
    _, v = read_value(values, key, int(dims[key]))
    return v


# ============================================================================ conversion checks
def _close(a, b, scale: float) -> bool:
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= 1e-8 * (1.0 + scale)))


def _probe_pixels(f, e_kernel, values) -> bool:
    z = np.asarray(f.measured().vector(), float)
    return _close(f.unwhitenedError(values), e_kernel, float(np.abs(z).max()))


def _probe_mono(f, e_kernel, values) -> bool:
    K = f.calibration()
    K2 = np.array([[K.fx(), K.skew()], [0.0, K.fy()]])
    z = np.asarray(f.measured(), float)
    return _close(f.unwhitenedError(values), K2 @ e_kernel, float(np.abs(z).max()))


def _probe_pose(f, e_kernel, values) -> bool:
    e = np.asarray(f.unwhitenedError(values), float)
    return _close(e, e_kernel, float(np.abs(e).max()))
