"""LOCK_BATCH / LOCK_INCREMENTAL behind the drop-in: GTSAM's ``BatchFixedLagSmoother`` /
``IncrementalFixedLagSmoother`` as they are, so the same user code compares them with FEJ."""
from __future__ import annotations

import math

import gtsam
import numpy as np

from fejgraph.engine.lock import GTSAM_BATCH, GTSAM_INCREMENTAL
from fejgraph.errors import ConfigError
from fejgraph.fixed_lag.convert import as_graph
from fejgraph.fixed_lag.result import FixedLagSmootherResult
from fejgraph.fixed_lag.validate import name_invalid, noise_sigmas_valid
from fejgraph.fixed_lag.window import Window
from fejgraph.gtsam_smoothers import batch_fixed_lag_covariance, gtsam_errors, marginal_covariance
from fejgraph.variants import Variant

__all__ = ["LockWindow"]


class LockWindow(Window):
    """GTSAM's smoother: BFLS with ``params`` if LM parameters (else the settings'), IFLS with ``params``
    if ``ISAM2Params`` (else GTSAM's defaults)."""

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
        if all(noise_sigmas_valid(f) for f in factors):
            try:
                if math.isfinite(as_graph(factors).error(vals)):   # errors are >= 0: a finite sum has finite terms
                    return
            except RuntimeError:
                pass                                             # named below, factor by factor
        name_invalid(factors, vals)

    def update(self, factors, theta, stamps, remove, new_keys, keys) -> FixedLagSmootherResult:
        with gtsam_errors():
            res = self.smoother.update(as_graph(factors), theta, stamps, remove)
        est = self.smoother.calculateEstimate()
        gone = {k for k in (*keys, *new_keys) if not est.exists(k)}
        return FixedLagSmootherResult(iterations=res.getIterations(), intermediateSteps=res.getIntermediateSteps(),
                                      nonlinearVariables=res.getNonlinearVariables(),
                                      linearVariables=res.getLinearVariables(), error=res.getError(),
                                      marginalizedKeys=tuple(sorted(gone)))

    def estimate(self) -> gtsam.Values:
        return self.smoother.calculateEstimate()

    def marginal_covariance(self, key: int, recoveries: dict) -> np.ndarray:
        """BFLS: :func:`fejgraph.gtsam_smoothers.batch_fixed_lag_covariance`; IFLS: iSAM2's, symmetrized."""
        if self.variant is Variant.LOCK_BATCH:
            return batch_fixed_lag_covariance(self.smoother, key)
        return marginal_covariance(self.smoother, key)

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
