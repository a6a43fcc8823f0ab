"""NEES on real data: the latest pose's error against a ground truth in the estimator's gauge.

The estimator's prior fixes its first clone ``(R_e0, p_e0)`` (position 0, yaw 0 and the roll and
pitch of the rest initialization). The ground truth is expressed in the frame of its first pose
``(R_0, p_0)`` with the position and the yaw of that pose removed, roll and pitch kept: the
yaw is the rotation about the world z axis (gravity) that takes the first ground-truth pose
closest to the estimator's first pose::

    M = R_0 R_e0^T,   psi = atan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])
    T_g_w = (Rz(psi)^T, p_e0 - Rz(psi)^T p_0),   T_gt' = T_g_w T_gt

(``psi`` maximizes ``trace(Rz(psi)^T M)``; what is left between ``R_0`` and ``R_e0`` is tilt.)
Euler yaw (``atan2(R[1, 0], R[0, 0])``) would not do: EuRoC's IMU has its x axis up, pitch near
90 degrees, where Euler yaw and roll mix. The ground truth and the estimate then describe the
same quantity, so the smoother's covariance applies to their difference (as in the
gauge-fixed simulations).

Errors in GTSAM's chart (``xi = T_est.localCoordinates(T_gt')``, ``[w, v]`` with
``T_gt' = T_est Exp(xi)``: :func:`fejgraph.metrics.pose_errors`, as in the simulations) with the covariance ``P`` the smoother reports for the pose:

- 6-dof: ``xi^T P^-1 xi``;
- 4-dof (position and yaw, the VIO directions the prior fixes): ``e = J xi`` with
  ``J = [[e_z^T R, 0], [0, R]]`` (4x6: world-frame rotation error's z component, world-frame
  position error ``R v``), ``NEES_4 = e^T (J P J^T)^-1 e``.

One sequence is one run: no Monte-Carlo average, and successive steps share most of their
error (correlated in time), so the time average is not ``chi2(dof)/N``-distributed; a per-step
95 % band of one ``chi2(dof)`` variable is the reference that applies.
"""
from __future__ import annotations

import numpy as np

from fejgraph.metrics import chi2_band, pose_errors
from fejgraph.trajectory_metrics import associate

__all__ = ["yaw_of", "first_pose_gauge", "nees_6dof", "nees_4dof", "nees_series",
           "nees_summary"]


def yaw_of(R: np.ndarray) -> float:
    """Rotation about the world z axis closest to ``R``: ``atan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1])``."""
    R = np.asarray(R, float)
    return float(np.arctan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1]))


def first_pose_gauge(T_gt: np.ndarray, T_est0: np.ndarray | None = None) -> np.ndarray:
    """``T_gt`` (n, 4, 4) in the estimator's gauge: the first pose's position and yaw (about world z)
    moved onto those of ``T_est0`` (default identity: origin, yaw 0), roll and pitch kept."""
    T_gt = np.asarray(T_gt, float)
    T_e0 = np.eye(4) if T_est0 is None else np.asarray(T_est0, float)
    psi = yaw_of(T_gt[0, :3, :3] @ T_e0[:3, :3].T)
    c, s = np.cos(psi), np.sin(psi)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T_g_w = np.eye(4)
    T_g_w[:3, :3] = Rz.T
    T_g_w[:3, 3] = T_e0[:3, 3] - Rz.T @ T_gt[0, :3, 3]
    return T_g_w @ T_gt


def _quad(e: np.ndarray, S: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", e, np.linalg.solve(S, e[..., None])[..., 0])


def nees_6dof(xi: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``xi^T P^-1 xi`` per step."""
    return _quad(np.asarray(xi, float), np.asarray(P, float))


def nees_4dof(T_est: np.ndarray, xi: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Position + yaw NEES ``(J xi)^T (J P J^T)^-1 (J xi)`` per step (module docstring)."""
    R = np.asarray(T_est, float)[..., :3, :3]
    n = R.shape[0]
    J = np.zeros((n, 4, 6))
    J[:, 0, :3] = R[:, 2, :]           # e_z^T R: yaw component of the world-frame rotation error
    J[:, 1:, 3:] = R
    e = np.einsum("nij,nj->ni", J, np.asarray(xi, float))
    S = J @ np.asarray(P, float) @ np.swapaxes(J, 1, 2)
    return _quad(e, S)


def nees_series(t_est, T_est, P, t_gt, T_gt, max_dt: float = 0.01) -> dict:
    """Associate by stamp, express the ground truth in the first-pose gauge, NEES per associated step.

    The gauge's first pose is the ground truth at the estimate's first associated stamp, moved onto
    the estimate there (:func:`first_pose_gauge`).
    Returns ``{"t", "nees_4dof", "nees_6dof", "xi"}`` (``t`` the estimate's stamps). A step whose
    covariance is not finite or not positive definite (FIXED holds the pose it froze at zero covariance)
    has no NEES: NaN there, counted as ``undefined`` by :func:`nees_summary`.
    """
    ie, ig = associate(np.asarray(t_est, float), np.asarray(t_gt, float), max_dt)
    if len(ie) == 0:
        z = np.zeros(0)
        return {"t": z, "nees_4dof": z, "nees_6dof": z, "xi": np.zeros((0, 6))}
    Te, Pe = np.asarray(T_est, float)[ie], np.asarray(P, float)[ie]
    Tg = first_pose_gauge(np.asarray(T_gt, float)[ig], Te[0])
    xi = pose_errors(Te, Tg)
    ok = np.all(np.isfinite(Pe.reshape(len(Pe), -1)), axis=1)
    if ok.any():
        ok[ok] = np.linalg.eigvalsh(0.5 * (Pe[ok] + np.swapaxes(Pe[ok], 1, 2)))[:, 0] > 0.0
    n4, n6 = np.full(len(ie), np.nan), np.full(len(ie), np.nan)
    if ok.any():
        n6[ok] = nees_6dof(xi[ok], Pe[ok])
        n4[ok] = nees_4dof(Te[ok], xi[ok], Pe[ok])
    return {"t": np.asarray(t_est, float)[ie], "nees_4dof": n4, "nees_6dof": n6, "xi": xi}


def nees_summary(series: dict, level: float = 0.95) -> dict:
    """Time-averaged NEES (4- and 6-dof), median, and the share of steps inside one ``chi2(dof)`` band."""
    out = {"n": int(len(series["t"])), "undefined": int(np.sum(~np.isfinite(np.asarray(series["nees_6dof"], float)))),
           "note": "one run, correlated in time: compare with dof; the band is that of a single step"}
    for name, dof in (("nees_4dof", 4), ("nees_6dof", 6)):
        x = np.asarray(series[name], float)
        x = x[np.isfinite(x)]
        lo, hi = chi2_band(dof, 1, level)
        out[name] = {"dof": dof, "mean": float(x.mean()) if x.size else None,
                     "median": float(np.median(x)) if x.size else None,
                     "band_one_step_95": [lo, hi],
                     "fraction_inside": float(np.mean((x >= lo) & (x <= hi))) if x.size else None}
    return out
