"""Which estimator core the study back ends drive, and the study's Levenberg-Marquardt settings on the engine.

``"engine"`` (default): :class:`fejgraph.engine.Smoother`, the core of ``fejgraph.FixedLagSmoother``,
on GTSAM's native factors; ``"kernels"``: :class:`fejgraph.smoother.SlidingWindowSmoother` with the
batched numpy kernels, the core the published tables were computed on (docs/results.md names it in
their commands). Both take the same measurements and the same policies.
"""
from __future__ import annotations

from fejgraph.validation import Choices

__all__ = ["CORES", "DEFAULT_CORE", "LEGACY_CORE", "check_core", "study_lm_settings", "optimize"]

CORES = Choices("estimator core", {
    "engine": "fejgraph.engine.Smoother, the core of fejgraph.FixedLagSmoother, on GTSAM's native factors",
    "kernels": "fejgraph.SlidingWindowSmoother on batched numpy kernels (the published tables' core)",
}, default="engine")
DEFAULT_CORE = CORES.default
#: the core of a saved sweep whose settings name none (sweeps record the core unless it is this one,
#: the default when they were started)
LEGACY_CORE = "kernels"


def check_core(core: str) -> str:
    """``core`` if it names a core, else ``ValueError`` naming them."""
    return CORES.check(core)


def study_lm_settings(params=None):
    """The core's settings equal to the study smoother's ``params``: the same iteration cap (10),
    tolerances and lambda schedule; the absolute tolerance is halved because GTSAM's error is
    ``0.5 sum ||e||^2`` and the study smoother's cost ``sum ||e||^2``. The damping differs: the
    core adds ``lambda I`` (GTSAM's), the study smoother added ``lambda diag(H)``
    (``LMSettings(diagonal_damping=True, min_diagonal=1e-9)`` gives the latter; on the 30 s stereo
    run, seed 0, it moved FEJ's mean NEES by 0.02 % and STANDARD's from 10.20 to 7.71, further from
    the kernels core's 10.86, so damping is not what separates the cores and the engine keeps
    GTSAM's ``lambda I``; docs/figures/engine_schur.md). ``params``: a
    :class:`fejgraph.smoother.SmootherParams` (default: its defaults); returns an
    :class:`fejgraph.engine.LMSettings`."""
    from fejgraph.engine import LMSettings
    from fejgraph.smoother import SmootherParams

    params = SmootherParams() if params is None else params
    return LMSettings(max_iterations=params.max_iterations, relative_error_tol=params.relative_tol,
                      absolute_error_tol=0.5 * params.absolute_tol, lambda_initial=params.lambda_initial,
                      lambda_factor=params.lambda_factor, lambda_upper_bound=params.lambda_max)


def _retry_settings(lm):
    """The settings :func:`optimize` retries with, in order (built only when a first try failed)."""
    from dataclasses import replace

    if not lm.qr:
        yield replace(lm, qr=True)
    lam = lm.lambda_initial * lm.lambda_factor
    while lam <= lm.lambda_upper_bound:
        yield replace(lm, lambda_initial=lam)
        lam *= lm.lambda_factor


def optimize(core, lm):
    """``core.optimize()``, and where GTSAM refuses a trial's linear system (``IndeterminantLinearSystem``,
    an :class:`~fejgraph.errors.UnderconstrainedError`), again from the same estimate: first on GTSAM's
    multifrontal QR (``lm.qr``), then with ``lambda_initial`` raised by ``lambda_factor`` up to
    ``lambda_upper_bound`` (GTSAM's ``LevenbergMarquardtOptimizer`` raises lambda on a failed solve; the
    kernel smoother did too). GTSAM's Cholesky (``choleskyPartial``) rejects a frontal whose last pivot
    ``R_jj`` is below ``2^-12`` alone or ``2^12`` times smaller than the one before it, as in a VINS window
    under DROP with one clone (global position and yaw held only by IMU dead reckoning, information ~1e-8
    beside 1e10 on the bias random walk) although the damped information is positive definite; QR has no
    such test, but converting a Cholesky-made marginal prior for it can fail the same way. Returns the
    core's result and the number of repeated optimizations."""
    from fejgraph.errors import UnderconstrainedError

    try:
        try:
            return core.optimize(), 0
        except UnderconstrainedError as exc:
            last = exc
        for n, s in enumerate(_retry_settings(lm), 1):
            core.lm = s
            try:
                return core.optimize(), n
            except UnderconstrainedError as exc:
                last = exc
        raise last
    finally:
        core.lm = lm
