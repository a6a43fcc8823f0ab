"""The back ends' Levenberg-Marquardt settings on :class:`fejgraph.engine.Smoother`, and their optimization
retried where GTSAM refuses a linear system."""
from __future__ import annotations

__all__ = ["study_lm_settings", "optimize"]


def study_lm_settings(lambda_initial: float | None = None):
    """The studies' :class:`fejgraph.engine.LMSettings`: at most 10 iterations per ``optimize``, relative
    decrease tolerance 1e-5, absolute 5e-11 (the study smoother's 1e-10 on ``sum ||e||^2``; GTSAM's
    error is ``0.5 sum ||e||^2``), lambda from ``lambda_initial`` (default 1e-5) by factors of 10 up to
    1e10, and Marquardt's damping ``lambda max(diag(H), 1e-9)`` (GTSAM's ``diagonalDamping``), the
    damping of the core the published tables were computed on. With GTSAM's default ``lambda I``
    instead, a VINS window, whose information spans 1e-8 (global position and yaw) to 1e10 (bias
    random walk), is damped unevenly: on Gore at 3 px, MARG with FEJ and one clone diverged within
    10 iterations a step (ATE 8.9 m over the 172 s of runs 0-1, against 0.35 m on the kernels core
    and 0.52 m with this damping; docs/figures/vins_gore_cores.md)."""
    from fejgraph.engine import LMSettings

    return LMSettings(max_iterations=10, relative_error_tol=1e-5, absolute_error_tol=0.5 * 1e-10,
                      lambda_initial=1e-5 if lambda_initial is None else float(lambda_initial),
                      lambda_factor=10.0, lambda_upper_bound=1e10, diagonal_damping=True, min_diagonal=1e-9)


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
