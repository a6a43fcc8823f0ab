"""Which estimator core the study back ends drive, and the study's Levenberg-Marquardt settings on the engine.

``"kernels"`` (default): :class:`fejgraph.smoother.SlidingWindowSmoother` with the batched numpy
kernels; ``"engine"``: :class:`fejgraph.engine.Smoother` (the core of ``fejgraph.FixedLagSmoother``)
on GTSAM's native factors. Both take the same measurements and the same policies.
"""
from __future__ import annotations

from fejgraph.engine import LMSettings
from fejgraph.smoother import SmootherParams

__all__ = ["CORES", "DEFAULT_CORE", "check_core", "study_lm_settings", "optimize"]

CORES = ("kernels", "engine")
DEFAULT_CORE = "kernels"


def check_core(core: str) -> str:
    if core not in CORES:
        raise ValueError(f"core must be one of {', '.join(CORES)}, got {core!r}")
    return core


def study_lm_settings(params: SmootherParams = SmootherParams()) -> LMSettings:
    """The core's settings equal to the study smoother's ``params``: the same iteration cap (10),
    tolerances and lambda schedule; the absolute tolerance is halved because GTSAM's error is
    ``0.5 sum ||e||^2`` and the study smoother's cost ``sum ||e||^2``. The damping differs: the
    core adds ``lambda I`` (GTSAM's), the study smoother added ``lambda diag(H)``."""
    return LMSettings(max_iterations=params.max_iterations, relative_error_tol=params.relative_tol,
                      absolute_error_tol=0.5 * params.absolute_tol, lambda_initial=params.lambda_initial,
                      lambda_factor=params.lambda_factor, lambda_upper_bound=params.lambda_max)


def optimize(core, lm: LMSettings):
    """``core.optimize()``; where GTSAM refuses a trial's linear system (``IndeterminantLinearSystem``, an
    :class:`~fejgraph.errors.UnderconstrainedError`: its Cholesky rejects a frontal whose last two pivots
    differ by more than 2^12, as a stiff VINS window's bias and pose blocks do although the damped
    information is positive definite), again from the same estimate with ``lambda_initial`` times
    ``lambda_factor``, up to ``lambda_upper_bound`` (GTSAM's ``LevenbergMarquardtOptimizer`` raises lambda
    on a failed solve; the kernel smoother did too). Returns the core's result and the retries."""
    from dataclasses import replace

    from fejgraph.errors import UnderconstrainedError

    lam, retries = lm.lambda_initial, 0
    try:
        while True:
            core.lm = replace(lm, lambda_initial=lam)
            try:
                return core.optimize(), retries
            except UnderconstrainedError:
                lam *= lm.lambda_factor
                if lam > lm.lambda_upper_bound:
                    raise
                retries += 1
    finally:
        core.lm = lm
