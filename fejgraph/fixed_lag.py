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
from fejgraph.engine.value_types import default_has_first_estimate, typed_value, value_type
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

class _Window:
    """One fixed-lag window behind :class:`FixedLagSmoother`: it optimizes, marginalizes and answers the
    queries; the drop-in converts and checks the input and keeps the keys' bookkeeping."""

    core: Smoother | None = None     #: the FEJ core (None for GTSAM's own smoothers)
    monitor = None                   #: the core's ObservabilityMonitor, or None
    passthrough = None               #: whose other public attributes the drop-in exposes (GTSAM's smoother)

    def __init__(self, variant: Variant, lag: float):
        self.variant, self.lag = variant, lag
        self.smoother = None         #: the estimator underneath

    def set_lag(self, lag: float) -> None:
        self.lag = lag

    def ordering(self, keys) -> gtsam.Ordering:
        o = gtsam.Ordering()
        for k in keys:
            o.push_back(k)
        return o

    def first_estimate(self, key: int):
        return None

    # Each window: timestamps(), n_slots(), check_factors(factors, theta), update(factors, theta, stamps,
    # remove, new_keys, keys) -> FixedLagSmootherResult, estimate(), marginal_covariance(key, recoveries),
    # linearization_point(), delta(), factors().


class _CoreWindow(_Window):
    """FEJ / STANDARD / FIXED / BATCH: :class:`fejgraph.engine.Smoother` with GTSAM's timestamp rule."""

    def __init__(self, variant, lag, settings, params, has_first_estimate, monitor):
        super().__init__(variant, lag)
        self.core = self.smoother = Smoother(variant, settings, has_first_estimate or default_has_first_estimate)
        self.core.monitor = self.monitor = monitor
        self.core.fold_priors = True
        self.stamps: dict[int, float] = {}

    def timestamps(self) -> dict:
        return dict(self.stamps)

    def n_slots(self) -> int:
        return len(self.core.factors)

    def check_factors(self, factors, theta) -> None:
        """No constrained noise model; valid noise sigmas (the error is checked by :meth:`update`: the
        optimization evaluates it first)."""
        for i, f in enumerate(factors):
            if _constrained(f):
                raise ConfigError(
                    f"new factor {i} ({type(f).__name__}) on {', '.join(key_name(int(k)) for k in f.keys())}: a "
                    "constrained (hard) noise model is not supported by the FEJ core (its solve and "
                    "marginalization are weighted least squares); use a small sigma, e.g. "
                    "gtsam.noiseModel.Isotropic.Sigma(d, 1e-6)")
        if not all(_noise_sigmas_valid(f) for f in factors):
            _name_invalid(factors, self.core.values, theta)

    def _due(self) -> list[int]:
        """Keys to marginalize: ``stamp < latest - lag`` (keys without a stamp never)."""
        if self.variant is Variant.BATCH or not self.stamps or not math.isfinite(self.lag):
            return []
        cut = max(self.stamps.values()) - self.lag
        return [k for k, t in self.stamps.items() if t < cut]

    def update(self, factors, theta, stamps, remove, new_keys, keys):
        kept = dict(self.stamps)
        try:
            with self.core.transaction():
                return self._update(factors, theta, stamps, remove, new_keys, keys)
        except BaseException:
            self.stamps = kept              # the window was restored; so are the timestamps
            raise

    def _update(self, factors, theta, stamps, remove, new_keys, keys):
        core = self.core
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
                _name_invalid(factors, core.values)          # raises; the transaction restores the window
        self.stamps.update(stamps)
        marg = self._due()
        opt = core.optimize(initial_error=e0)
        prior_slots: tuple = ()
        if marg:
            m = core._marginalize(marg)
            deleted = sorted(set(deleted) | set(m.removed_slots))
            prior_slots = m.prior_slots
            for k in marg:
                self.stamps.pop(k, None)
        n_fe = core.first.size()
        return FixedLagSmootherResult(iterations=opt.iterations, intermediateSteps=opt.trials,
                                      nonlinearVariables=len(keys) + len(new_keys) - len(marg) - n_fe,
                                      linearVariables=n_fe, error=opt.error_after, marginalizedKeys=tuple(marg),
                                      marginalFactorIndices=tuple(prior_slots), deletedFactorIndices=tuple(deleted))

    def estimate(self) -> gtsam.Values:
        return self.core.values

    def first_estimate(self, key: int):
        if not self.core.first.exists(key):
            return None
        return typed_value(self.core.first, key, self.core.type_of(key))

    def marginal_covariance(self, key: int, recoveries: dict) -> np.ndarray:
        C, how = recover_covariance(self.core, key)
        recoveries[how.step] = recoveries.get(how.step, 0) + 1
        return C

    def linearization_point(self) -> gtsam.Values:
        return self.core.linearization_point()

    def delta(self) -> gtsam.VectorValues:
        return self.core.linearization_point().localCoordinates(self.core.values)

    def factors(self) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        g.push_back(self.core.graph())
        return g


class _LockWindow(_Window):
    """LOCK_BATCH / LOCK_INCREMENTAL: GTSAM's ``BatchFixedLagSmoother`` / ``IncrementalFixedLagSmoother``."""

    def __init__(self, variant, lag, settings, params, has_first_estimate, monitor):
        super().__init__(variant, lag)
        if monitor is not None:
            raise ConfigError(f"monitor: {variant.value} runs GTSAM's own smoother, which the observability "
                              "monitor cannot see into; use fej, standard or fixed")
        if variant is Variant.LOCK_BATCH:
            lm = params if isinstance(params, gtsam.LevenbergMarquardtParams) else settings.to_gtsam()
            self.smoother = GTSAM_BATCH(lag, lm)
        else:
            self.smoother = (GTSAM_INCREMENTAL(lag, params) if isinstance(params, gtsam.ISAM2Params)
                             else GTSAM_INCREMENTAL(lag))
        self.passthrough = self.smoother

    def set_lag(self, lag: float) -> None:
        self.lag = lag
        self.smoother.setSmootherLag(lag)

    def timestamps(self) -> dict:
        return dict(self.smoother.timestamps())

    def n_slots(self) -> int:
        return self.smoother.getFactors().size()

    def check_factors(self, factors, theta) -> None:
        """Valid noise sigmas and a finite error at the estimate with the new values."""
        vals = gtsam.Values(self.smoother.calculateEstimate())
        vals.insert(theta)
        if all(_noise_sigmas_valid(f) for f in factors):
            try:
                if math.isfinite(_graph(factors).error(vals)):    # errors are >= 0: a finite sum has finite terms
                    return
            except RuntimeError:
                pass                                              # named below, factor by factor
        _name_invalid(factors, vals)

    def update(self, factors, theta, stamps, remove, new_keys, keys):
        with gtsam_errors():
            res = self.smoother.update(_graph(factors), theta, stamps, remove)
        est = self.smoother.calculateEstimate()
        gone = {k for k in (*keys, *new_keys) if not est.exists(k)}
        return FixedLagSmootherResult(iterations=res.getIterations(), intermediateSteps=res.getIntermediateSteps(),
                                      nonlinearVariables=res.getNonlinearVariables(),
                                      linearVariables=res.getLinearVariables(), error=res.getError(),
                                      marginalizedKeys=tuple(sorted(gone)))

    def estimate(self) -> gtsam.Values:
        return self.smoother.calculateEstimate()

    def marginal_covariance(self, key: int, recoveries: dict) -> np.ndarray:
        if self.variant is Variant.LOCK_BATCH:
            return batch_fixed_lag_covariance(self.smoother, key)
        with gtsam_errors(key):
            C = np.asarray(self.smoother.marginalCovariance(key))
        return 0.5 * (C + C.T)

    def linearization_point(self) -> gtsam.Values:
        return self.smoother.getLinearizationPoint()

    def delta(self) -> gtsam.VectorValues:
        return self.smoother.getDelta()

    def ordering(self, keys) -> gtsam.Ordering:
        if hasattr(self.smoother, "getOrdering"):
            return self.smoother.getOrdering()
        return super().ordering(keys)

    def factors(self) -> gtsam.NonlinearFactorGraph:
        return self.smoother.getFactors()


def _graph(factors) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        graph.push_back(f)
    return graph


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
        lag = _check_lag(smootherLag)
        settings, self._params = _lm_settings(params)
        self._order: dict[int, None] = {}        # active keys in insertion order
        self._ever: set[int] = set()
        #: how many covariances each step of :func:`~fejgraph.covariance.recover_covariance` gave
        self.covariance_recoveries: dict[int, int] = {}
        window = _LockWindow if self._variant.is_gtsam else _CoreWindow
        self._window = window(self._variant, lag, settings, self._params, has_first_estimate, monitor)

    # ------------------------------------------------------------------ basics
    @property
    def variant(self) -> Variant:
        return self._variant

    @property
    def monitor(self):
        """The :class:`fejgraph.observability.ObservabilityMonitor` given to the constructor (or None): it
        records, at every marginalization, the information the marginal priors gained along the
        unobservable directions (0 for FEJ; grows for STANDARD) and warns once past its threshold."""
        return self._window.monitor

    @property
    def is_lock(self) -> bool:
        return self._variant.is_gtsam

    @property
    def core(self) -> Smoother | None:
        """The :class:`fejgraph.engine.Smoother` (None for the LOCK variants)."""
        return self._window.core

    @property
    def smoother(self):
        """The core smoother, or GTSAM's own smoother for the LOCK variants."""
        return self._window.smoother

    def smootherLag(self) -> float:
        return self._window.lag

    def setSmootherLag(self, smootherLag: float) -> None:
        self._window.set_lag(_check_lag(smootherLag))

    def params(self):
        return self._params

    def timestamps(self) -> dict:
        return self._window.timestamps()

    def __repr__(self) -> str:
        return f"FixedLagSmoother(variant={self._variant.value}, lag={self._window.lag}, {len(self._order)} keys)"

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
            res = self._window.update(factors, theta, stamps, remove, new_keys, self._order)
        self._ever.update(new_keys)
        for k in new_keys:
            self._order[k] = None
        for k in res.marginalizedKeys:
            self._order.pop(k, None)
        res.wall_ms = (time.perf_counter() - t0) * 1e3
        return res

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
        n_slots = self._window.n_slots()
        for i in remove:
            if not 0 <= i < n_slots:
                raise IndexError(f"factorsToRemove: index {i} is not a factor slot (0..{n_slots - 1})")
        if new_keys:
            _check_values_finite(theta, new_keys)
        if factors:
            self._window.check_factors(factors, theta)

    # ------------------------------------------------------------------ queries
    def _check_key(self, key: int) -> None:
        if key not in self._order:
            if key in self._ever:
                raise MarginalizedKeyError(f"key {key_name(key)} was marginalized out of the window")
            raise UnknownKeyError(f"key {key_name(key)} has no value in the smoother")

    def calculateEstimate(self, keys=None):
        """All active values (``gtsam.Values``); ``keys`` a sequence: those; an int: that key's value, typed."""
        if keys is None:
            return gtsam.Values(self._window.estimate())
        if isinstance(keys, (int, np.integer)):
            key = int(keys)
            self._check_key(key)
            vals = self._window.estimate()
            return typed_value(vals, key, value_type(vals, key))
        keys = [int(k) for k in keys]
        for k in keys:
            self._check_key(k)
        return self._window.estimate().extract(keys)

    def _typed(self, key, type_name: str):
        key = int(key)
        self._check_key(key)
        try:
            return typed_value(self._window.estimate(), key, type_name)
        except RuntimeError as exc:
            raise TypeError(f"key {key_name(key)}: {exc}") from exc

    def __getattr__(self, name):
        # calculateEstimate<Type>(key) for every type gtsam.Values has an accessor for
        if name.startswith("calculateEstimate") and len(name) > len("calculateEstimate"):
            type_name = name[len("calculateEstimate"):]
            if hasattr(gtsam.Values, f"at{type_name}"):
                return lambda key: self._typed(key, type_name)
        passthrough = getattr(self.__dict__.get("_window"), "passthrough", None)
        if passthrough is not None and not name.startswith("_"):
            return getattr(passthrough, name)
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    def first_estimate(self, key):
        """The first estimate of ``key`` in its own type, or None (none yet, or a LOCK variant)."""
        key = int(key)
        self._check_key(key)
        return self._window.first_estimate(key)

    def marginalCovariance(self, key) -> np.ndarray:
        """Marginal covariance of ``key`` in its type's chart at the estimate (Pose2: x, y, theta).

        FEJ / STANDARD / FIXED / BATCH: :func:`fejgraph.covariance.recover_covariance`, the studies'
        recovery (GTSAM's ``Marginals``; where its Cholesky fails, a square-root elimination; then
        without numerically rank-deficient landmarks). ``covariance_recoveries`` counts the step
        that gave each covariance (``{1: n1, 2: n2, 3: n3}``). LOCK_BATCH:
        :func:`fejgraph.gtsam_smoothers.batch_fixed_lag_covariance`; LOCK_INCREMENTAL: iSAM2's."""
        key = int(key)
        self._check_key(key)
        with blas_limit(self._blas):
            return self._window.marginal_covariance(key, self.covariance_recoveries)

    def getLinearizationPoint(self) -> gtsam.Values:
        """Where the Jacobians are evaluated: the first estimate of each key that has one, else the estimate."""
        return self._window.linearization_point()

    def getDelta(self) -> gtsam.VectorValues:
        """``calculateEstimate() (-) getLinearizationPoint()`` per key (zero for keys without a first estimate)."""
        return self._window.delta()

    def getOrdering(self) -> gtsam.Ordering:
        """The active keys in insertion order."""
        return self._window.ordering(self._order)

    def getFactors(self) -> gtsam.NonlinearFactorGraph:
        """The active factors in GTSAM's slot layout (holes are None); marginal factors as LinearContainerFactor."""
        return self._window.factors()
