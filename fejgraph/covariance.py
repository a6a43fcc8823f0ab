"""Marginal covariance of one key of a :class:`fejgraph.engine.Smoother` window, with two recoveries.

:func:`recover_covariance` tries, in order, until one succeeds:

1. ``core.covariance(key)``: GTSAM's ``Marginals`` on the FEJ information (Cholesky);
2. a square-root elimination (:func:`covariance_by_elimination`): the whitened Jacobian of the
   window, every other key eliminated first by Householder QR, so the conditioning is not squared.
   Under DROP with one clone the marginal prior carries IMU information only and the information on
   global position and yaw decays like dead reckoning (measured on Gore: 1.4e-8 m^-2 after 134 s
   beside 1e10 on the gyro-bias random walk); beyond ~1e16 the normal equations are not positive
   definite in double precision although the problem is well posed;
3. step 2 on a copy of the window without the landmarks whose vision information is numerically
   rank deficient (``lambda_min < 1e-12 lambda_max``, :data:`LANDMARK_RANK_RTOL`; seen on Gore at
   3 px in the final rest under DROP: one measurement left, eigenvalues 2.9 and 2.7e16, the estimate
   within about 1e-6 m of the camera): a point seen once tells nothing about the poses. The
   estimator keeps them; only this covariance ignores them.

Where all three fail, the last :class:`~fejgraph.errors.UnderconstrainedError` is raised.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import scipy.linalg as sla

from fejgraph.errors import UnderconstrainedError, key_name

__all__ = ["recover_covariance", "covariance_by_elimination", "CovarianceRecovery", "LANDMARK_RANK_RTOL",
           "COLUMN_RANK_TOL"]

#: landmarks ignored by step 3: ``lambda_min < LANDMARK_RANK_RTOL * lambda_max`` of their 3x3 information
LANDMARK_RANK_RTOL = 1e-12
#: an eliminated column ``j`` with ``|R_jj| <= COLUMN_RANK_TOL * ||a_j||`` is not determined (step 2)
COLUMN_RANK_TOL = 1e-12


@dataclass(frozen=True)
class CovarianceRecovery:
    """Which step of :func:`recover_covariance` gave the covariance, and how many landmarks step 3 ignored."""

    step: int = 1
    landmarks_ignored: int = 0


def _sqrt_rows(lin: gtsam.GaussianFactorGraph, cols: dict, dims: dict, n: int) -> np.ndarray:
    """The window's whitened Jacobian ``A`` (rows of every factor; a Hessian factor ``G`` as
    ``sqrt(w) V^T`` of ``G = V diag(w) V^T``), over the columns ``cols`` (key -> column range; keys
    absent, e.g. frozen, are left out)."""
    blocks = []
    for i in range(lin.size()):
        f = lin.at(i)
        if f is None or f.empty():
            continue
        keys = [int(k) for k in f.keys()]
        if isinstance(f, gtsam.HessianFactor):
            G = np.asarray(f.information())
            w, V = np.linalg.eigh(0.5 * (G + G.T))
            keep = w > 0
            A = np.sqrt(w[keep])[:, None] * V[:, keep].T
        else:
            A = np.asarray(f.augmentedJacobian())[:, :-1]
        rows = np.zeros((A.shape[0], n))
        o = 0
        for k in keys:
            if k in cols:
                rows[:, cols[k]] = A[:, o:o + dims[k]]
            o += dims[k]
        blocks.append(rows)
    return np.vstack(blocks) if blocks else np.zeros((0, n))


def covariance_by_elimination(core, key: int, column_rank_tol: float = COLUMN_RANK_TOL) -> np.ndarray:
    """Marginal covariance of ``key`` from a square-root elimination of every other key (module step 2).

    The whitened FEJ Jacobian of the window (the same linearization as ``core.covariance``), columns
    of every other key first, is factored by Householder QR; a pivot ``|R_jj| <= column_rank_tol ||a_j||``
    of an eliminated column raises :class:`UnderconstrainedError` (``|R_jj| / ||a_j||`` is the sine of
    the angle between column ``j`` and those before it: independent of units and stiffness). The
    remaining block ``R_kk`` is ``key``'s square-root information; ``C = V diag(1 / s^2) V^T`` from
    its SVD ``R_kk = U diag(s) V^T``.
    """
    key = int(key)
    lin = core.linearize(gradient=False)
    order = [k for k in core.keys() if k != key and k not in core.frozen] + [key]
    cols, o = {}, 0
    for k in order:
        cols[k] = slice(o, o + core.dims[k])
        o += core.dims[k]
    A = _sqrt_rows(lin, cols, core.dims, o)
    d = core.dims[key]
    dm = o - d
    norms = np.linalg.norm(A[:, :dm], axis=0)
    M = np.zeros((max(A.shape[0], o), o), order="F")
    M[:A.shape[0]] = A
    R = sla.qr(M, mode="r", overwrite_a=True, check_finite=False)[0][:o]
    piv = np.abs(np.diag(R[:dm, :dm]))
    if dm and np.any(piv <= column_rank_tol * norms):
        bad = sorted({k for k in order[:-1] if np.any(piv[cols[k]] <= column_rank_tol * norms[cols[k]])})
        raise UnderconstrainedError(f"covariance of {key_name(key)}: the window is under-constrained along "
                                    f"{', '.join(key_name(k) for k in bad[:4])}", tuple(bad))
    _, sv, Vt = np.linalg.svd(R[dm:, dm:])
    if sv.min() <= 0:
        raise UnderconstrainedError(f"key {key_name(key)} is unobserved (rank {int(np.sum(sv > 0))} of {d})", (key,))
    C = (Vt.T / sv**2) @ Vt
    return 0.5 * (C + C.T)


def recover_covariance(core, key: int) -> tuple[np.ndarray, CovarianceRecovery]:
    """``(C, how)``: the marginal covariance of ``key`` by the first step of the module docstring that succeeds."""
    try:
        return core.covariance(key), CovarianceRecovery(1)
    except UnderconstrainedError:
        pass
    try:
        return covariance_by_elimination(core, key), CovarianceRecovery(2)
    except UnderconstrainedError:
        from fejgraph.policies import prune_weak_landmarks
        snap = core.snapshot()
        try:
            ignored = prune_weak_landmarks(core, rank_rtol=LANDMARK_RANK_RTOL)
            if not ignored:
                raise
            C = covariance_by_elimination(core, key)
        finally:
            core.restore(snap)
        return C, CovarianceRecovery(3, len(ignored))
