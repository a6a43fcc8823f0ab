"""``FixedLagSmoother``, the drop-in: GTSAM's fixed-lag smoother API over a window
(:mod:`fejgraph.fixed_lag.window`), the core's or GTSAM's own, chosen by the variant."""
from __future__ import annotations

import time

import gtsam
import numpy as np

from fejgraph.engine.blas import blas_limit
from fejgraph.engine.smoother import Smoother
from custom_factors.values import typed_value, value_type
from fejgraph.engine.admission import check_factor_keys, check_known, check_new_keys, check_values_finite
from fejgraph.errors import MarginalizedKeyError, UnknownKeyError, key_name
from fejgraph.fixed_lag.convert import as_factors, as_stamps, check_blas_threads, check_lag, parse_variant
from fejgraph.fixed_lag.core_window import CoreWindow
from fejgraph.fixed_lag.lock_window import LockWindow
from fejgraph.fixed_lag.params import lm_settings
from fejgraph.variants import Variant

__all__ = ["FixedLagSmoother"]


class FixedLagSmoother:
    """GTSAM's fixed-lag smoother API with FEJ marginalization (see :mod:`fejgraph.fixed_lag`).

    ``FixedLagSmoother(smootherLag=0.0, params=None, variant=Variant.FEJ, has_first_estimate=None,
    blas_threads=1, monitor=None)``; ``has_first_estimate(key, type_name) -> bool`` chooses which keys get
    first estimates (default: every type but ``ConstantBias`` and calibrations); ``blas_threads`` caps
    BLAS threads inside ``update`` and ``marginalCovariance`` (``None``: leave them alone);
    ``monitor``: an :class:`fejgraph.observability.ObservabilityMonitor` that records the spurious
    information of every marginalization (FEJ, STANDARD, FIXED).
    """

    def __init__(self, smootherLag: float = 0.0, params=None, variant=Variant.FEJ, has_first_estimate=None,
                 blas_threads: int | None = 1, monitor=None):
        self._blas = check_blas_threads(blas_threads)
        self._variant = parse_variant(variant)
        lag = check_lag(smootherLag)
        settings, self._params = lm_settings(params)
        self._order: dict[int, None] = {}        # active keys in insertion order
        self._ever: set[int] = set()
        #: how many covariances each step of :func:`~fejgraph.covariance.recover_covariance` gave
        self.covariance_recoveries: dict[int, int] = {}
        window = LockWindow if self._variant.is_gtsam else CoreWindow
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
        """True for LOCK_BATCH / LOCK_INCREMENTAL (GTSAM's own smoothers)."""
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
        self._window.set_lag(check_lag(smootherLag))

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
        factors = as_factors(newFactors)
        theta = newTheta if newTheta is not None else gtsam.Values()
        stamps = as_stamps(timestamps)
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
        """The update's input, checked before anything changes (for GTSAM's own smoothers too)."""
        new = set(new_keys)
        active = self._order
        check_new_keys(new_keys, active, self._ever, " (give it a new timestamp to keep it in the window)")
        for k in stamps:
            if k not in new and k not in active:
                if k in self._ever:
                    raise MarginalizedKeyError(f"timestamp for key {key_name(k)}, which was already marginalized")
                raise UnknownKeyError(f"timestamp for key {key_name(k)}, which has no value in the smoother "
                                      "(insert it in newTheta in the same update)")
        for i, f in enumerate(factors):
            if not isinstance(f, gtsam.NonlinearFactor):
                raise TypeError(f"new factor {i} is a {type(f).__name__}, not a gtsam.NonlinearFactor")
        check_factor_keys(factors, active, self._ever, new, " (insert it in newTheta in the same update)")
        n_slots = self._window.n_slots()
        for i in remove:
            if not 0 <= i < n_slots:
                raise IndexError(f"factorsToRemove: index {i} is not a factor slot (0..{n_slots - 1})")
        if new_keys and self.is_lock:      # the core's insert checks the same, in the update's transaction
            check_values_finite(theta, new_keys)
        if factors:
            self._window.check_factors(factors, theta)

    # ------------------------------------------------------------------ queries
    def _check_key(self, key: int) -> None:
        check_known(key, self._order, self._ever)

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
