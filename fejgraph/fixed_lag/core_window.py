"""FEJ / STANDARD / FIXED / BATCH behind the drop-in: :class:`fejgraph.engine.Smoother` with GTSAM's
timestamp rule (a key with ``stamp < latest - lag`` is marginalized; a key without a stamp never)."""
from __future__ import annotations

import math

import gtsam
import numpy as np

from fejgraph.covariance import recover_covariance
from fejgraph.engine.smoother import Smoother
from custom_factors.values import typed_value
from fejgraph.engine.value_types import default_has_first_estimate
from fejgraph.fixed_lag.result import FixedLagSmootherResult
from fejgraph.fixed_lag.validate import check_not_constrained, name_invalid, noise_sigmas_valid
from fejgraph.fixed_lag.window import Window
from fejgraph.variants import Variant

__all__ = ["CoreWindow"]


class CoreWindow(Window):
    """The core's window; ``has_first_estimate(key, type_name)`` chooses the keys with first estimates."""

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
        """No constrained noise model, valid noise sigmas; the error is checked by :meth:`update`
        (the optimization evaluates it first)."""
        check_not_constrained(factors)
        if not all(noise_sigmas_valid(f) for f in factors):
            name_invalid(factors, self.core.values, theta)

    def _due(self) -> list[int]:
        """Keys to marginalize: ``stamp < latest - lag`` (keys without a stamp never)."""
        if self.variant is Variant.BATCH or not self.stamps or not math.isfinite(self.lag):
            return []
        cut = max(self.stamps.values()) - self.lag
        return [k for k, t in self.stamps.items() if t < cut]

    def update(self, factors, theta, stamps, remove, new_keys, keys) -> FixedLagSmootherResult:
        kept = dict(self.stamps)
        try:
            with self.core.transaction():
                return self._update(factors, theta, stamps, remove, new_keys, keys)
        except BaseException:
            self.stamps = kept              # the window was restored; so are the timestamps
            raise

    def _update(self, factors, theta, stamps, remove, new_keys, keys) -> FixedLagSmootherResult:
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
                name_invalid(factors, core.values)           # raises; the transaction restores the window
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
        """:func:`fejgraph.covariance.recover_covariance`; ``recoveries[step]`` counts the step that gave it."""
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
