"""``FixedLagSmoother``: GTSAM's fixed-lag smoother API on fejgraph's FEJ core (:class:`fejgraph.engine.Smoother`).

A drop-in for ``gtsam.BatchFixedLagSmoother`` and ``gtsam.IncrementalFixedLagSmoother``::

    smoother = fejgraph.FixedLagSmoother(lag)              # was gtsam.BatchFixedLagSmoother(lag)
    smoother.update(new_factors, new_values, new_timestamps)
    pose = smoother.calculateEstimatePose2(key)

``update`` inserts the new values, adds the new factors (any ``gtsam.NonlinearFactor``: noise-model
factors with any noise model, ``CustomFactor``, smart factors, ``LinearContainerFactor``), removes
``factorsToRemove``, optimizes with GTSAM's batch smoother's Levenberg-Marquardt loop and then
marginalizes every key with ``stamp < latest - lag`` (GTSAM's rule). Values of any GTSAM type.
Everything numerical is GTSAM's C++ (see :mod:`fejgraph.engine`).

Variants (``variant=``): ``FEJ`` (default), ``STANDARD``, ``FIXED``, ``BATCH`` (never marginalizes)
run on the core; ``LOCK_BATCH`` / ``LOCK_INCREMENTAL`` run GTSAM's own classes, so the same
user code compares them.

Where fejgraph follows GTSAM:

- a key without a timestamp is kept and never marginalized;
- ``getFactors()`` is GTSAM's slot layout (holes are ``None``, reused first-in first-out), the
  marginal factors are ``LinearContainerFactor``; indices are what ``factorsToRemove`` takes;
- ``params``: ``gtsam.LevenbergMarquardtParams`` (the loop's settings), or ``gtsam.ISAM2Params``
  (accepted for the incremental smoother's signature; the core then uses GTSAM's LM defaults);
- ``error`` in the result is GTSAM's ``0.5 sum ||e||^2`` (robust: the loss).

Where fejgraph is stricter on purpose (each error names the key or factor; the smoother is unchanged):

- a new value that is not finite, a factor whose error at the values is not finite (NaN/inf
  measurement or value) or whose noise
  sigmas are NaN or negative -> :class:`~fejgraph.errors.InvalidMeasurementError` (an infinite
  sigma, a zero precision, is accepted as in GTSAM);
- a marginalized key inserted again, or a factor on one -> :class:`~fejgraph.errors.MarginalizedKeyError`;
- a key inserted twice -> :class:`~fejgraph.errors.DuplicateKeyError`; a factor or timestamp on a
  key with no value -> :class:`~fejgraph.errors.UnknownKeyError`;
- a lag that is not a number, NaN or negative, LM settings that are not finite or out of range,
  ``blas_threads`` not an int >= 1 or None, a factor with a constrained (hard) noise model (FEJ and
  STANDARD; GTSAM's elimination handles it by QR) -> :class:`~fejgraph.errors.ConfigError` (a ``ValueError``).

Every ``update`` is all-or-nothing: if it raises, the smoother is as before the call.
"""
from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from fejgraph.covariance import recover_covariance
from fejgraph.engine.blas import blas_limit
from fejgraph.engine.lm import LMSettings
from fejgraph.engine.lock import GTSAM_BATCH, GTSAM_INCREMENTAL
from fejgraph.engine.smoother import Smoother
from fejgraph.engine.value_types import default_has_first_estimate, typed_value
from fejgraph.errors import (ConfigError, DuplicateKeyError, InvalidMeasurementError, MarginalizedKeyError,
                             TimestampError, UnknownKeyError, key_name)
from fejgraph.gtsam_smoothers import batch_fixed_lag_covariance, gtsam_errors
from fejgraph.variants import Variant

__all__ = ["FixedLagSmoother", "FixedLagSmootherResult"]


@dataclass
class FixedLagSmootherResult:
    """What ``update`` returns: GTSAM's ``FixedLagSmootherResult`` getters, plus attributes."""

    iterations: int = 0
    intermediateSteps: int = 0
    nonlinearVariables: int = 0
    linearVariables: int = 0
    error: float = 0.0
    marginalizedKeys: tuple = ()
    marginalFactorIndices: tuple = ()
    deletedFactorIndices: tuple = ()
    wall_ms: float = 0.0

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
              f"marginalized={len(self.marginalizedKeys)})")


def _parse_variant(variant) -> Variant:
    if isinstance(variant, Variant):
        return variant
    name = str(variant).strip().lower().replace("_", "-")
    if name == "lock":
        return Variant.LOCK_BATCH
    for v in Variant:
        if v.value == name:
            return v
    raise ValueError(f"unknown variant {variant!r}; one of {', '.join(v.value for v in Variant)} or 'lock'")


def _lm_settings(params) -> tuple[LMSettings, object]:
    """(core settings, what ``params()`` returns) from the constructor's ``params``."""
    if params is None:
        p = gtsam.LevenbergMarquardtParams()
        return LMSettings.from_gtsam(p), p
    if isinstance(params, gtsam.LevenbergMarquardtParams):
        return LMSettings.from_gtsam(params), params
    if isinstance(params, LMSettings):
        return params, params.to_gtsam()
    if isinstance(params, gtsam.ISAM2Params):
        return LMSettings(), params
    raise TypeError(f"params must be gtsam.LevenbergMarquardtParams, gtsam.ISAM2Params or fejgraph.engine.LMSettings, "
                    f"got {type(params).__name__}")


def _as_factors(newFactors) -> list:
    if newFactors is None:
        return []
    if isinstance(newFactors, gtsam.NonlinearFactorGraph):
        return [f for f in (newFactors.at(i) for i in range(newFactors.size())) if f is not None]
    if isinstance(newFactors, gtsam.NonlinearFactor):
        return [newFactors]
    return list(newFactors)


def _as_stamps(timestamps) -> dict:
    if timestamps is None:
        return {}
    items = timestamps.items() if hasattr(timestamps, "items") else timestamps
    out = {}
    for k, t in items:
        t = float(t)
        if not math.isfinite(t):
            raise TimestampError(f"timestamp of key {key_name(int(k))} is {t}, not finite")
        out[int(k)] = t
    return out


def _check_lag(lag) -> float:
    if isinstance(lag, bool) or not isinstance(lag, numbers.Real):
        raise ConfigError(f"smootherLag must be a number, got {lag!r} ({type(lag).__name__})")
    lag = float(lag)
    if math.isnan(lag) or lag < 0:
        raise ConfigError(f"smootherLag must be >= 0 (inf: never marginalize), got {lag}")
    return lag


def _check_blas_threads(n):
    if n is None:
        return None
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ConfigError(f"blas_threads must be an int >= 1 or None, got {n!r}")
    return int(n)


def _check_values_finite(theta: gtsam.Values, keys) -> None:
    """Every new value is finite (``x (-) x`` in its own chart is finite only then)."""
    d = theta.localCoordinates(theta)
    if np.isfinite(d.vector()).all():
        return
    bad = next(k for k in keys if not np.all(np.isfinite(d.at(k))))
    raise InvalidMeasurementError(f"value of new key {key_name(bad)} is not finite (NaN or inf)")


_VALID_MODELS: dict = {}      # id(model) -> (model, valid): models are shared by many factors


def _noise_sigmas_valid(f) -> bool:
    try:
        model = f.noiseModel()
    except AttributeError:
        return True
    hit = _VALID_MODELS.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    if len(_VALID_MODELS) > 4096:
        _VALID_MODELS.clear()
    ok = _sigmas_valid(model)
    _VALID_MODELS[id(model)] = (model, ok)
    return ok


def _constrained(f) -> bool:
    """``f`` has a ``noiseModel.Constrained`` (possibly inside a robust model)."""
    try:
        model = f.noiseModel()
    except AttributeError:
        return False
    while isinstance(model, gtsam.noiseModel.Robust):
        model = model.noise()
    return isinstance(model, gtsam.noiseModel.Constrained)


def _sigmas_valid(model) -> bool:
    while isinstance(model, gtsam.noiseModel.Robust):
        model = model.noise()
    try:
        s = np.asarray(model.sigmas(), float)
    except (AttributeError, RuntimeError):
        return True
    return bool(not np.any(np.isnan(s)) and np.all(s >= 0))   # inf: a zero precision, legitimate in GTSAM


class FixedLagSmoother:
    """GTSAM's fixed-lag smoother API with FEJ marginalization (see the module docstring).

    ``FixedLagSmoother(smootherLag=0.0, params=None, variant=Variant.FEJ, has_first_estimate=None,
    blas_threads=1, monitor=None)``; ``has_first_estimate(key, type_name) -> bool`` chooses which keys get
    first estimates (default: every type but ``ConstantBias`` and calibrations); ``blas_threads`` caps
    BLAS threads inside ``update`` and ``marginalCovariance`` (``None``: leave them alone);
    ``monitor``: an :class:`fejgraph.observability.ObservabilityMonitor` that records the spurious
    information of every marginalization (FEJ, STANDARD, FIXED).
    """

    def __init__(self, smootherLag: float = 0.0, params=None, variant=Variant.FEJ, has_first_estimate=None,
                 blas_threads: int | None = 1, monitor=None):
        self._blas = _check_blas_threads(blas_threads)
        self._variant = _parse_variant(variant)
        self._lag = _check_lag(smootherLag)
        self._settings, self._params = _lm_settings(params)
        self._stamps: dict[int, float] = {}
        self._order: dict[int, None] = {}        # active keys in insertion order
        self._ever: set[int] = set()
        self._inner = None
        self._core = None
        #: how many covariances each step of :func:`~fejgraph.covariance.recover_covariance` gave
        self.covariance_recoveries: dict[int, int] = {}
        if monitor is not None and self._variant in (Variant.LOCK_BATCH, Variant.LOCK_INCREMENTAL):
            raise ConfigError(f"monitor: {self._variant.value} runs GTSAM's own smoother, which the observability "
                              "monitor cannot see into; use fej, standard or fixed")
        if self._variant is Variant.LOCK_BATCH:
            lm = self._params if isinstance(self._params, gtsam.LevenbergMarquardtParams) else self._settings.to_gtsam()
            self._inner = GTSAM_BATCH(self._lag, lm)
        elif self._variant is Variant.LOCK_INCREMENTAL:
            self._inner = (GTSAM_INCREMENTAL(self._lag, self._params) if isinstance(self._params, gtsam.ISAM2Params)
                           else GTSAM_INCREMENTAL(self._lag))
        else:
            self._core = Smoother(self._variant, self._settings, has_first_estimate or default_has_first_estimate)
            self._core.monitor = monitor
            self._core.fold_priors = True

    # ------------------------------------------------------------------ basics
    @property
    def variant(self) -> Variant:
        return self._variant

    @property
    def monitor(self):
        """The :class:`fejgraph.observability.ObservabilityMonitor` given to the constructor (or None): it
        records, at every marginalization, the information the marginal priors gained along the
        unobservable directions (0 for FEJ; grows for STANDARD) and warns once past its threshold."""
        return None if self._core is None else self._core.monitor

    @property
    def is_lock(self) -> bool:
        return self._inner is not None

    @property
    def core(self) -> Smoother | None:
        """The :class:`fejgraph.engine.Smoother` (None for the LOCK variants)."""
        return self._core

    @property
    def smoother(self):
        """The core smoother, or GTSAM's own smoother for the LOCK variants."""
        return self._inner if self.is_lock else self._core

    def smootherLag(self) -> float:
        return self._lag

    def setSmootherLag(self, smootherLag: float) -> None:
        self._lag = _check_lag(smootherLag)
        if self.is_lock:
            self._inner.setSmootherLag(self._lag)

    def params(self):
        return self._params

    def timestamps(self) -> dict:
        return dict(self._inner.timestamps()) if self.is_lock else dict(self._stamps)

    def __repr__(self) -> str:
        return f"FixedLagSmoother(variant={self._variant.value}, lag={self._lag}, {len(self._order)} keys)"

    def print(self, s: str = "") -> None:  # noqa: A003 - GTSAM's name
        print(f"{s}{self!r}")

    def equals(self, other, tol: float = 1e-9) -> bool:
        if not isinstance(other, FixedLagSmoother) or other.variant is not self.variant:
            return False
        if abs(other.smootherLag() - self.smootherLag()) > tol or other.timestamps() != self.timestamps():
            return False
        return self.calculateEstimate().equals(other.calculateEstimate(), tol)

    # ------------------------------------------------------------------ update
    def update(self, newFactors=None, newTheta=None, timestamps=None, factorsToRemove=()):
        """Add factors and values, re-stamp keys, optimize, marginalize keys older than the lag."""
        factors = _as_factors(newFactors)
        theta = newTheta if newTheta is not None else gtsam.Values()
        stamps = _as_stamps(timestamps)
        remove = [int(i) for i in factorsToRemove]
        new_keys = [int(k) for k in theta.keys()]
        t0 = time.perf_counter()
        with blas_limit(self._blas):
            self._validate(factors, theta, new_keys, stamps, remove)
            if self.is_lock:
                res = self._update_lock(factors, theta, stamps, remove, new_keys)
            else:
                kept = dict(self._stamps)
                try:
                    with self._core.transaction():
                        res = self._update_core(factors, theta, stamps, remove, new_keys)
                except BaseException:
                    self._stamps = kept              # the window was restored; so are the timestamps
                    raise
        res.wall_ms = (time.perf_counter() - t0) * 1e3
        return res

    def _active(self, key: int) -> bool:
        return key in self._order

    def _validate(self, factors, theta, new_keys, stamps, remove) -> None:
        new = set(new_keys)
        active = self._order
        for k in new_keys:
            if k in active:
                raise DuplicateKeyError(f"key {key_name(k)} is already in the smoother; a key is inserted once "
                                        "(give it a new timestamp to keep it in the window)")
            if k in self._ever:
                raise MarginalizedKeyError(f"key {key_name(k)} was marginalized out of the window and cannot be "
                                           "inserted again; use a new key")
        for k in stamps:
            if k not in new and k not in active:
                if k in self._ever:
                    raise MarginalizedKeyError(f"timestamp for key {key_name(k)}, which was already marginalized")
                raise UnknownKeyError(f"timestamp for key {key_name(k)}, which has no value in the smoother "
                                      "(insert it in newTheta in the same update)")
        for i, f in enumerate(factors):
            if not isinstance(f, gtsam.NonlinearFactor):
                raise TypeError(f"new factor {i} is a {type(f).__name__}, not a gtsam.NonlinearFactor")
            for k in f.keys():
                if k in new or k in active:
                    continue
                k = int(k)
                if k in self._ever:
                    raise MarginalizedKeyError(f"new factor {i} ({type(f).__name__}) is on key {key_name(k)}, "
                                               "which was already marginalized")
                raise UnknownKeyError(f"new factor {i} ({type(f).__name__}) is on key {key_name(k)}, which has "
                                      "no value (insert it in newTheta in the same update)")
        n_slots = self._inner.getFactors().size() if self.is_lock else len(self._core.factors)
        for i in remove:
            if not 0 <= i < n_slots:
                raise IndexError(f"factorsToRemove: index {i} is not a factor slot (0..{n_slots - 1})")
        if new_keys:
            _check_values_finite(theta, new_keys)
        if factors:
            self._check_finite(factors, theta)

    def _check_finite(self, factors, theta) -> None:
        """Each new factor's noise sigmas and its error at the current and new values must be finite.
        On the FEJ core the error is checked by :meth:`_update_core` (its optimization evaluates it first)."""
        if not self.is_lock:
            for i, f in enumerate(factors):
                if _constrained(f):
                    raise ConfigError(
                        f"new factor {i} ({type(f).__name__}) on {', '.join(key_name(int(k)) for k in f.keys())}: a "
                        "constrained (hard) noise model is not supported by the FEJ core (its solve and "
                        "marginalization are weighted least squares); use a small sigma, e.g. "
                        "gtsam.noiseModel.Isotropic.Sigma(d, 1e-6)")
            if all(_noise_sigmas_valid(f) for f in factors):
                return
            self._name_invalid(factors, self._core.values, theta)
        vals = gtsam.Values(self._inner.calculateEstimate())
        vals.insert(theta)
        if all(_noise_sigmas_valid(f) for f in factors):
            graph = gtsam.NonlinearFactorGraph()
            for f in factors:
                graph.push_back(f)
            try:
                if math.isfinite(graph.error(vals)):    # errors are >= 0: a finite sum has finite terms
                    return
            except RuntimeError:
                pass                                    # named below, factor by factor
        self._name_invalid(factors, vals)

    @staticmethod
    def _name_invalid(factors, vals: gtsam.Values, theta: gtsam.Values | None = None) -> None:
        """Raise :class:`InvalidMeasurementError` naming the first new factor whose error at ``vals`` (with
        ``theta``) is not finite or whose noise sigmas are invalid."""
        if theta is not None and theta.size() and not all(vals.exists(k) for k in theta.keys()):
            vals = gtsam.Values(vals)
            vals.insert(theta)
        for i, f in enumerate(factors):
            try:
                e = float(f.error(vals))
            except RuntimeError as exc:
                raise InvalidMeasurementError(f"new factor {i} ({type(f).__name__}) on "
                                              f"{', '.join(key_name(int(k)) for k in f.keys())}: {exc}") from exc
            if not math.isfinite(e) or not _noise_sigmas_valid(f):
                what = "error is" if not math.isfinite(e) else "noise sigmas are"
                raise InvalidMeasurementError(
                    f"new factor {i} ({type(f).__name__}) on {', '.join(key_name(int(k)) for k in f.keys())}: its "
                    f"{what} not valid (a NaN/inf measurement or value, or a NaN/negative noise sigma)")
        if theta is None:      # called because the window's error is not finite, yet no new factor's is
            raise InvalidMeasurementError("the window's error at the estimate is not finite, although every new "
                                          "factor's is (a factor in the window evaluates to NaN/inf)")

    def _due(self) -> list[int]:
        """Keys to marginalize: ``stamp < latest - lag`` (keys without a stamp never)."""
        if self._variant is Variant.BATCH or not self._stamps or not math.isfinite(self._lag):
            return []
        cut = max(self._stamps.values()) - self._lag
        return [k for k, t in self._stamps.items() if t < cut]

    def _update_lock(self, factors, theta, stamps, remove, new_keys):
        graph = gtsam.NonlinearFactorGraph()
        for f in factors:
            graph.push_back(f)
        with gtsam_errors():
            res = self._inner.update(graph, theta, stamps, remove)
        self._ever.update(new_keys)
        before = set(self._order) | set(new_keys)
        self._stamps = dict(self._inner.timestamps())
        for k in new_keys:
            self._order[k] = None
        est = self._inner.calculateEstimate()
        gone = {k for k in before if not est.exists(k)}
        for k in gone:
            self._order.pop(k, None)
        return FixedLagSmootherResult(iterations=res.getIterations(), intermediateSteps=res.getIntermediateSteps(),
                                      nonlinearVariables=res.getNonlinearVariables(),
                                      linearVariables=res.getLinearVariables(), error=res.getError(),
                                      marginalizedKeys=tuple(sorted(gone)))

    def _update_core(self, factors, theta, stamps, remove, new_keys):
        core = self._core
        if new_keys:
            core.insert(theta)
        core.add_factors(factors)
        deleted = core.remove_factors(remove) if remove else []
        e0 = None
        if factors:
            try:
                e0 = core._lm_error(core.values)           # the optimization's first evaluation
            except RuntimeError:
                e0 = math.nan
            if not math.isfinite(e0):
                self._name_invalid(factors, core.values)     # raises; the transaction restores the window
        self._stamps.update(stamps)
        marg = self._due()
        opt = core.optimize(initial_error=e0)
        prior_slots: tuple = ()
        if marg:
            m = core._marginalize(marg)
            deleted = sorted(set(deleted) | set(m.removed_slots))
            prior_slots = m.prior_slots
            for k in marg:
                self._stamps.pop(k, None)
        self._ever.update(new_keys)
        for k in new_keys:
            self._order[k] = None
        for k in marg:
            self._order.pop(k, None)
        n_fe = core.first.size()
        return FixedLagSmootherResult(iterations=opt.iterations, intermediateSteps=opt.trials,
                                      nonlinearVariables=len(self._order) - n_fe, linearVariables=n_fe,
                                      error=opt.error_after, marginalizedKeys=tuple(marg),
                                      marginalFactorIndices=tuple(prior_slots), deletedFactorIndices=tuple(deleted))

    # ------------------------------------------------------------------ queries
    def _check_key(self, key: int) -> None:
        if not self._active(key):
            if key in self._ever:
                raise MarginalizedKeyError(f"key {key_name(key)} was marginalized out of the window")
            raise UnknownKeyError(f"key {key_name(key)} has no value in the smoother")

    def _estimate(self) -> gtsam.Values:
        return self._inner.calculateEstimate() if self.is_lock else self._core.values

    def calculateEstimate(self, keys=None):
        """All active values (``gtsam.Values``); ``keys`` a sequence: those; an int: that key's value, typed."""
        if keys is None:
            return gtsam.Values(self._estimate())
        if isinstance(keys, (int, np.integer)):
            key = int(keys)
            self._check_key(key)
            vals = self._estimate()
            from fejgraph.engine.value_types import value_type
            return typed_value(vals, key, value_type(vals, key))
        keys = [int(k) for k in keys]
        for k in keys:
            self._check_key(k)
        return self._estimate().extract(keys)

    def _typed(self, key, type_name: str):
        key = int(key)
        self._check_key(key)
        try:
            return typed_value(self._estimate(), key, type_name)
        except RuntimeError as exc:
            raise TypeError(f"key {key_name(key)}: {exc}") from exc

    def __getattr__(self, name):
        # calculateEstimate<Type>(key) for every type gtsam.Values has an accessor for
        if name.startswith("calculateEstimate") and len(name) > len("calculateEstimate"):
            type_name = name[len("calculateEstimate"):]
            if hasattr(gtsam.Values, f"at{type_name}"):
                return lambda key: self._typed(key, type_name)
        inner = self.__dict__.get("_inner")
        if inner is not None and not name.startswith("_"):
            return getattr(inner, name)
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    def first_estimate(self, key):
        """The first estimate of ``key`` in its own type, or None (none yet, or a LOCK variant)."""
        key = int(key)
        self._check_key(key)
        if self.is_lock or not self._core.first.exists(key):
            return None
        return typed_value(self._core.first, key, self._core.type_of(key))

    def marginalCovariance(self, key) -> np.ndarray:
        """Marginal covariance of ``key`` in its type's chart at the estimate (Pose2: x, y, theta).

        FEJ / STANDARD / FIXED / BATCH: :func:`fejgraph.covariance.recover_covariance`, the studies'
        recovery (GTSAM's ``Marginals``; where its Cholesky fails, a square-root elimination; then
        without numerically rank-deficient landmarks). ``covariance_recoveries`` counts the step
        that gave each covariance (``{1: n1, 2: n2, 3: n3}``)."""
        key = int(key)
        self._check_key(key)
        if self._variant is Variant.LOCK_BATCH:
            return batch_fixed_lag_covariance(self._inner, key)
        if self._variant is Variant.LOCK_INCREMENTAL:
            with gtsam_errors(key):
                C = np.asarray(self._inner.marginalCovariance(key))
            return 0.5 * (C + C.T)
        with blas_limit(self._blas):
            C, how = recover_covariance(self._core, key)
        self.covariance_recoveries[how.step] = self.covariance_recoveries.get(how.step, 0) + 1
        return C

    def getLinearizationPoint(self) -> gtsam.Values:
        """Where the Jacobians are evaluated: the first estimate of each key that has one, else the estimate."""
        return self._inner.getLinearizationPoint() if self.is_lock else self._core.linearization_point()

    def getDelta(self) -> gtsam.VectorValues:
        """``calculateEstimate() (-) getLinearizationPoint()`` per key (zero for keys without a first estimate)."""
        if self.is_lock:
            return self._inner.getDelta()
        return self._core.linearization_point().localCoordinates(self._core.values)

    def getOrdering(self) -> gtsam.Ordering:
        """The active keys in insertion order."""
        if self.is_lock and hasattr(self._inner, "getOrdering"):
            return self._inner.getOrdering()
        o = gtsam.Ordering()
        for k in self._order:
            o.push_back(k)
        return o

    def getFactors(self) -> gtsam.NonlinearFactorGraph:
        """The active factors in GTSAM's slot layout (holes are None); marginal factors as LinearContainerFactor."""
        if self.is_lock:
            return self._inner.getFactors()
        g = gtsam.NonlinearFactorGraph()
        g.push_back(self._core.graph())
        return g
