"""Chi-square gating of new measurements at the predicted state (outlier rejection before the smoother).

For a measurement ``z`` of a kernel ``h`` on keys ``x_1..x_k`` with whitening ``W``
(``W^T W = R^-1``), the innovation at the predicted state ``x_hat`` is ``e = h(x_hat) - z`` with
covariance (first order, keys taken as uncorrelated)::

    S = R + sum_k H_k P_k H_k^T,        d^2 = e^T S^-1 e  ~  chi2(m)

``H_k`` the kernel's Jacobian at ``x_hat``, ``P_k`` the covariance of the prediction of key ``k``
(``None``: known exactly). A measurement passes when ``d^2 <= chi2.ppf(prob, m)`` (default
``prob = 0.99``: 11.34 for a 3-row stereo factor, 9.21 for a 2-row monocular one). Ignoring the
pose-landmark correlation overstates ``S`` (both share the drift of the window), so the gate errs
on the side of keeping inliers.

The VO front ends predict the new pose by constant velocity; its error is several pixels when
projected (landmark depth errors dominate: a stereo point at 8 m has a depth sigma of about 1.5 m
from one measurement). :func:`refine_pose` first fits the predicted pose to the gated
observations (pose-only IRLS Gauss-Newton on the innovation whitened by ``S``, landmarks held;
a Cauchy kernel by default, Huber in the KITTI front end :mod:`realdata.kitti_frontend`), then
:func:`gate` tests every observation at the refined pose.

Everything is batched: one kernel call per iteration for all observations.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from custom_factors.lie import se3_exp
from fejgraph.robust import Cauchy

__all__ = ["GateResult", "chi2_threshold", "innovation", "gate", "refine_pose", "gate_observations"]


@dataclass(frozen=True)
class GateResult:
    """Outcome of a chi-square gate over N measurements."""

    accept: np.ndarray     #: (N,) bool, the measurements that pass
    d2: np.ndarray         #: (N,) squared Mahalanobis distance of each innovation (inf if invalid)
    threshold: float       #: chi2.ppf(prob, dof)
    dof: int
    T_refined: np.ndarray | None = None  #: the pose the gate was evaluated at, if it was refined

    @property
    def n_rejected(self) -> int:
        return int(np.count_nonzero(~self.accept))


def chi2_threshold(dof: int, prob: float = 0.99) -> float:
    """``chi2.ppf(prob, dof)``."""
    if not 0.0 < prob < 1.0:
        raise ValueError(f"gate probability must be in (0, 1), got {prob}")
    from scipy.stats import chi2

    return float(chi2.ppf(prob, int(dof)))


def _sqrt_info(sqrt_info, n: int, m: int) -> np.ndarray:
    W = np.asarray(sqrt_info, dtype=float)
    if W.ndim == 0 or W.shape == (m,):
        W = np.diag(np.broadcast_to(1.0 / W, (m,)))
    return np.broadcast_to(W, (n, m, m))


def innovation(kernel, meas: dict, cur: tuple, sqrt_info, covs=None):
    """Innovations ``e`` (N, m), their covariances ``S`` (N, m, m), Jacobians at ``cur`` and a validity mask.

    ``sqrt_info``: a sigma (scalar or (m,)) or square-root information (m, m) / (N, m, m).
    ``covs``: one entry per key of the kernel, ``None`` or (d_k, d_k) / (N, d_k, d_k).
    """
    e, H = kernel.evaluate(meas, cur, None, True)
    n, m = e.shape
    W = _sqrt_info(sqrt_info, n, m)
    Winv = np.linalg.inv(W)
    S = Winv @ np.swapaxes(Winv, 1, 2)
    for Hk, Pk in zip(H, covs or [None] * len(H)):
        if Pk is not None:
            S = S + Hk @ np.broadcast_to(np.asarray(Pk, float), (n,) + Hk.shape[2:] * 2) @ np.swapaxes(Hk, 1, 2)
    valid = np.all(np.isfinite(e), axis=1)
    if hasattr(kernel, "camera_points"):
        valid &= kernel.camera_points(cur)[:, 2] > 1e-6
    return e, S, H, valid


def _mahalanobis(e: np.ndarray, S: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d^2 and S^-1/2 e (Cholesky-whitened innovation); invalid rows get inf and 0."""
    Sv = np.where(valid[:, None, None], S, np.eye(S.shape[1]))
    Lc = np.linalg.cholesky(Sv)
    ew = np.linalg.solve(Lc, np.where(valid[:, None], e, 0.0)[:, :, None])[:, :, 0]
    d2 = np.where(valid, np.sum(ew * ew, axis=1), np.inf)
    return d2, ew, Lc


def gate(kernel, meas: dict, cur: tuple, sqrt_info, covs=None, prob: float = 0.99) -> GateResult:
    """Chi-square gate of N measurements at the predicted values ``cur`` (module docstring)."""
    e, S, _, valid = innovation(kernel, meas, cur, sqrt_info, covs)
    d2, _, _ = _mahalanobis(e, S, valid)
    thr = chi2_threshold(e.shape[1], prob)
    return GateResult(d2 <= thr, d2, thr, int(e.shape[1]))


def refine_pose(kernel, meas: dict, T_pred: np.ndarray, points: np.ndarray, sqrt_info, point_covs=None,
                robust=None, iterations: int = 8, tol: float = 1e-9) -> np.ndarray:
    """Pose-only IRLS Gauss-Newton of ``T_pred`` against fixed points, on the ``S``-whitened innovation.

    ``robust``: a :mod:`fejgraph.robust` kernel, default ``Cauchy(2)``. A redescending kernel is
    needed here: with landmarks known only from one stereo view the pose is weakly determined
    along the yaw / sideways-translation ambiguity, and the bounded but non-vanishing pull of a
    few gross outliers under Huber slid the pose 0.7 m along it in the VO room.

    Kernel keys must be (Pose3, Point3). Stops after ``iterations`` or when ``max |dx| < tol``.
    Returns the refined (4, 4) pose; ``T_pred`` if there are fewer than three valid observations or
    the normal equations are singular.
    """
    T = np.asarray(T_pred, dtype=float).copy()
    n = len(points)
    robust = Cauchy(2.0) if robust is None else robust
    for _ in range(iterations):
        cur = (np.broadcast_to(T, (n, 4, 4)), points)
        e, S, H, valid = innovation(kernel, meas, cur, sqrt_info, [None, point_covs])
        if np.count_nonzero(valid) < 3:
            break
        d2, ew, Lc = _mahalanobis(e, S, valid)
        r = np.sqrt(np.where(valid, d2, 0.0))
        w = robust.weight(r) * valid
        A = np.linalg.solve(Lc, H[0])
        Hm = np.einsum("n,nki,nkj->ij", w, A, A)
        g = np.einsum("n,nki,nk->i", w, A, ew)
        try:
            dx = -np.linalg.solve(Hm, g)
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(dx)):
            break
        T = T @ se3_exp(dx[None])[0]
        if np.abs(dx).max() < tol:
            break
    return T


def gate_observations(kernel, z: np.ndarray, T_pred: np.ndarray, points: np.ndarray, sigma, point_covs=None,
                      pose_cov=None, prob: float = 0.99, refine: bool = True, robust=None, iterations: int = 8,
                      tol: float = 1e-9) -> GateResult:
    """Gate N observations ``z`` (N, m) of known points (N, 3) from one predicted camera pose.

    With ``refine`` the pose is first fitted to the observations (:func:`refine_pose` with ``robust``,
    ``iterations``, ``tol``) and the gate runs there without a pose term; otherwise at ``T_pred`` with
    ``pose_cov`` (6, 6) in ``S``.
    """
    z = np.asarray(z, dtype=float)
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    n = len(z)
    if n == 0:
        m = int(getattr(kernel, "residual_dim", z.shape[1] if z.ndim == 2 else 0))
        return GateResult(np.zeros(0, bool), np.zeros(0), chi2_threshold(max(m, 1), prob), m)
    meas = {"z": z}
    T = (refine_pose(kernel, meas, T_pred, points, sigma, point_covs, robust, iterations, tol) if refine
         else np.asarray(T_pred, float))
    res = gate(kernel, meas, (np.broadcast_to(T, (n, 4, 4)), points), sigma,
               [None if refine else pose_cov, point_covs], prob)
    return GateResult(res.accept, res.d2, res.threshold, res.dof, T if refine else None)
