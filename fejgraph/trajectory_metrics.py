"""Trajectory accuracy: timestamp association, rigid / position+yaw alignment, ATE and RPE.

Pure numpy on anything with ``stamps (n,)``, ``positions (n,3)`` and
``quats_xyzw (n,4)`` (e.g. :class:`fejgraph.io.Trajectory`); no file I/O.
Poses are ``T_world_body``. Alignment maps the estimate into the reference
frame, ``p' = R p_est + t``, ``R' = R R_est``. Numbers agree with evo's APE
(``align=True, correct_scale=False``) for ``Alignment.SE3``.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from fejgraph.errors import InvalidMeasurementError, TimestampError


class PoseSequence(Protocol):
    stamps: np.ndarray
    positions: np.ndarray
    quats_xyzw: np.ndarray


class Alignment(Enum):
    """How the estimate is aligned to the reference before ATE."""

    NONE = "none"  # R = I, t = 0 (gauge fixed, e.g. simulations with a first-pose prior)
    SE3 = "se3"  # Umeyama/Horn rigid alignment of positions, no scale (6 dof)
    POS_YAW = "pos_yaw"  # translation + rotation about world z (4 dof, the VIO gauge)


def associate(stamps_a, stamps_b, max_dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(ia, ib)`` matching each ``a`` to its nearest ``b`` with ``|t_a - t_b| <= max_dt``.

    Both stamp arrays must increase. Matches are unique: a ``b`` claimed by
    several ``a`` keeps the one closest in time (earliest on ties). Pairs are
    increasing in both indices.
    """
    a, b = np.asarray(stamps_a, float).ravel(), np.asarray(stamps_b, float).ravel()
    for name, s in (("stamps_a", a), ("stamps_b", b)):
        if s.size > 1 and np.any(np.diff(s) <= 0):
            raise TimestampError(f"associate: {name} are not strictly increasing")
    if a.size == 0 or b.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    j = np.clip(np.searchsorted(b, a), 1, b.size - 1) if b.size > 1 else np.zeros(a.size, np.int64)
    if b.size > 1:
        j = np.where(np.abs(b[j - 1] - a) <= np.abs(b[j] - a), j - 1, j)
    dt = np.abs(b[j] - a)
    ia = np.flatnonzero(dt <= max_dt)
    ib, d = j[ia], dt[ia]
    # uniqueness: order by (ib, dt), keep the first of each ib
    order = np.lexsort((d, ib))
    keep = order[np.r_[True, ib[order][1:] != ib[order][:-1]]] if order.size else order
    keep.sort()
    return ia[keep].astype(np.int64), ib[keep].astype(np.int64)


def _check_points(P_est, P_ref, n_min: int) -> tuple[np.ndarray, np.ndarray]:
    P_est, P_ref = np.asarray(P_est, float).reshape(-1, 3), np.asarray(P_ref, float).reshape(-1, 3)
    if P_est.shape != P_ref.shape:
        raise ValueError(f"alignment: {len(P_est)} estimated and {len(P_ref)} reference positions")
    if len(P_est) < n_min:
        raise InvalidMeasurementError(f"alignment needs at least {n_min} positions, got {len(P_est)}")
    if not (np.isfinite(P_est).all() and np.isfinite(P_ref).all()):
        raise InvalidMeasurementError("alignment: non-finite positions")
    return P_est, P_ref


def align_se3(P_est, P_ref) -> tuple[np.ndarray, np.ndarray]:
    """Rigid ``(R, t)`` minimizing ``sum_i ||p_ref,i - (R p_est,i + t)||^2`` (Umeyama 1991, scale 1).

    ``Sigma = 1/n sum (p_ref - mu_ref)(p_est - mu_est)^T = U D V^T``,
    ``R = U diag(1, 1, det(U V^T)) V^T``, ``t = mu_ref - R mu_est``.
    """
    P_est, P_ref = _check_points(P_est, P_ref, 3)
    mu_e, mu_r = P_est.mean(0), P_ref.mean(0)
    Sigma = (P_ref - mu_r).T @ (P_est - mu_e) / len(P_est)
    U, D, Vt = np.linalg.svd(Sigma)
    if np.count_nonzero(D > np.finfo(float).eps) < 2:
        raise InvalidMeasurementError("align_se3: positions are (nearly) collinear; the rotation is not determined")
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0])
    R = U @ S @ Vt
    return R, mu_r - R @ mu_e


def _rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def align_pos_yaw(P_est, P_ref) -> tuple[np.ndarray, np.ndarray]:
    """4-dof ``(R_z(theta), t)`` minimizing ``sum_i ||p_ref,i - (R_z p_est,i + t)||^2``.

    With centred positions ``e = p_est - mu_est``, ``r = p_ref - mu_ref``:
    ``theta = atan2(sum(e_x r_y - e_y r_x), sum(e_x r_x + e_y r_y))``,
    ``t = mu_ref - R_z mu_est``.
    """
    P_est, P_ref = _check_points(P_est, P_ref, 2)
    mu_e, mu_r = P_est.mean(0), P_ref.mean(0)
    e, r = P_est - mu_e, P_ref - mu_r
    A = np.sum(e[:, 0] * r[:, 0] + e[:, 1] * r[:, 1])
    B = np.sum(e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0])
    if np.hypot(A, B) <= np.finfo(float).eps * max(1.0, np.sum(e[:, :2] ** 2)):
        raise InvalidMeasurementError("align_pos_yaw: no horizontal motion; the yaw is not determined")
    R = _rot_z(np.arctan2(B, A))
    return R, mu_r - R @ mu_e


def _errors_after(R, t, P_e, P_r, R_e: Rotation, R_r: Rotation) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose ``(angle(R_ref^T R R_est) [deg], ||R p_est + t - p_ref|| [m])`` after the alignment ``(R, t)``."""
    rot_err = np.degrees((R_r.inv() * Rotation.from_matrix(R) * R_e).magnitude())
    return rot_err, np.linalg.norm(P_e @ R.T + t - P_r, axis=1)


def fit_alignment(P_est, P_ref, alignment: Alignment) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of ``alignment`` fitted on matched positions (identity for ``Alignment.NONE``)."""
    alignment = Alignment(alignment)
    if alignment is Alignment.SE3:
        return align_se3(P_est, P_ref)
    if alignment is Alignment.POS_YAW:
        return align_pos_yaw(P_est, P_ref)
    return np.eye(3), np.zeros(3)


@dataclass(frozen=True)
class AteResult:
    """Absolute trajectory error over the ``pairs`` (index into est, ref) after ``alignment``.

    ``pos_errors_m[i] = ||R p_est + t - p_ref||``,
    ``rot_errors_deg[i] = angle(R_ref^T R R_est)``; RMSEs are ``sqrt(mean(e^2))``.
    """

    pos_rmse_m: float
    rot_rmse_deg: float
    pos_errors_m: np.ndarray
    rot_errors_deg: np.ndarray
    stamps: np.ndarray
    pairs: np.ndarray
    alignment: Alignment
    R: np.ndarray
    t: np.ndarray


def _rotations(traj: PoseSequence, idx) -> Rotation:
    return Rotation.from_quat(np.asarray(traj.quats_xyzw, float)[idx])


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def _associated(traj_est, traj_ref, max_dt):
    ie, ir = associate(traj_est.stamps, traj_ref.stamps, max_dt)
    if ie.size == 0:
        raise TimestampError(f"no estimated stamp within {max_dt} s of a reference stamp")
    return ie, ir


def ate(traj_est: PoseSequence, traj_ref: PoseSequence, alignment: Alignment = Alignment.SE3,
        max_dt: float = 0.01) -> AteResult:  # fmt: skip
    """ATE of ``traj_est`` against ``traj_ref`` on associated stamps, after ``alignment`` (see :class:`AteResult`)."""
    alignment = Alignment(alignment)
    ie, ir = _associated(traj_est, traj_ref, max_dt)
    P_e, P_r = _check_points(np.asarray(traj_est.positions, float)[ie], np.asarray(traj_ref.positions, float)[ir], 1)
    R, t = fit_alignment(P_e, P_r, alignment)
    rot_err, pos_err = _errors_after(R, t, P_e, P_r, _rotations(traj_est, ie), _rotations(traj_ref, ir))
    return AteResult(_rmse(pos_err), _rmse(rot_err), pos_err, rot_err, np.asarray(traj_ref.stamps, float)[ir],
                     np.stack([ie, ir], 1), alignment, R, t)  # fmt: skip


def aligned_pose_errors(T_est, T_ref, alignment: Alignment = Alignment.POS_YAW) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose ``(rot_errors_deg, pos_errors_m)`` of (n, 4, 4) poses at common stamps after ``alignment``.

    The alignment ``(R, t)`` is fitted on the positions as in :func:`ate`;
    ``pos_errors_m[i] = ||R p_est,i + t - p_ref,i||``, ``rot_errors_deg[i] = angle(R_ref,i^T R R_est,i)``.
    For simulated VINS, ``Alignment.POS_YAW`` removes the unobservable initial error in yaw and
    position, which no estimator can reduce and which the unaligned error keeps for the whole run.
    """
    T_est, T_ref = np.asarray(T_est, float), np.asarray(T_ref, float)
    if T_est.shape != T_ref.shape or T_est.shape[1:] != (4, 4):
        raise ValueError(f"aligned_pose_errors: poses of shape {T_est.shape} and {T_ref.shape}, expected (n, 4, 4) both")
    P_e, P_r = _check_points(T_est[:, :3, 3], T_ref[:, :3, 3], 1)
    R, t = fit_alignment(P_e, P_r, alignment)
    return _errors_after(R, t, P_e, P_r, Rotation.from_matrix(T_est[:, :3, :3]), Rotation.from_matrix(T_ref[:, :3, :3]))


@dataclass(frozen=True)
class RpeResult:
    """Relative pose error over path-length segments of ``delta_m`` (``pairs``: reference indices ``(i, j)``).

    ``E = (T_ref,i^-1 T_ref,j)^-1 (T_est,i^-1 T_est,j)``; ``trans_errors_m = ||t(E)||``,
    ``rot_errors_deg = angle(R(E))``; RMSEs are ``sqrt(mean(e^2))``.
    """

    delta_m: float
    trans_rmse_m: float
    rot_rmse_deg: float
    trans_errors_m: np.ndarray
    rot_errors_deg: np.ndarray
    pairs: np.ndarray


def rpe(traj_est: PoseSequence, traj_ref: PoseSequence, delta_m: float, max_dt: float = 0.01) -> RpeResult:
    """RPE over distance segments: for each associated pose ``i``, ``j`` is the first later pose with
    ``s_j - s_i >= delta_m``, ``s`` the cumulative path length of the reference
    (``s_k = sum_{m<k} ||p_ref,m+1 - p_ref,m||`` over associated poses). No alignment is needed.
    """
    if not delta_m > 0:
        raise ValueError(f"rpe: delta_m must be positive, got {delta_m}")
    ie, ir = _associated(traj_est, traj_ref, max_dt)
    P_r, P_e = np.asarray(traj_ref.positions, float)[ir], np.asarray(traj_est.positions, float)[ie]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P_r, axis=0), axis=1))]
    i = np.arange(len(s))
    j = np.searchsorted(s, s + delta_m, side="left")
    j = np.maximum(j, i + 1)  # "later" even for a zero-length segment
    ok = j < len(s)
    i, j = i[ok], j[ok]
    if i.size == 0:
        raise InvalidMeasurementError(f"rpe: reference path ({s[-1]:.3f} m) is shorter than delta_m = {delta_m} m")
    Rr, Re = _rotations(traj_ref, ir), _rotations(traj_est, ie)
    # relative motions in the frame of pose i: R_ij = R_i^T R_j, t_ij = R_i^T (p_j - p_i)
    dR_r, dR_e = Rr[i].inv() * Rr[j], Re[i].inv() * Re[j]
    dt_r, dt_e = Rr[i].inv().apply(P_r[j] - P_r[i]), Re[i].inv().apply(P_e[j] - P_e[i])
    # E = (dT_r)^-1 dT_e: rotation dR_r^T dR_e, translation dR_r^T (dt_e - dt_r)
    trans_err = np.linalg.norm(dt_e - dt_r, axis=1)  # ||dR_r^T x|| = ||x||
    rot_err = np.degrees((dR_r.inv() * dR_e).magnitude())
    return RpeResult(float(delta_m), _rmse(trans_err), _rmse(rot_err), trans_err, rot_err,
                     np.stack([ir[i], ir[j]], 1))  # fmt: skip
