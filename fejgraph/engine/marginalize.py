"""Marginalization of ``x_M`` into priors on the Markov blanket ``x_R`` by GTSAM's partial elimination.

The factors touching ``x_M`` are linearized by the FEJ rule (:mod:`fejgraph.engine.linearize`;
the keys of ``x_R`` that have no first estimate get one just before, equal to their estimate)
and ``x_M`` is eliminated with ``GaussianFactorGraph.eliminatePartialMultifrontal``. What
remains is the Schur complement over ``x_R`` (Dong-Si & Mourikis eq. 11-12, Chen et al.
eq. 39-40): information ``A_RR - A_RM A_MM^-1 A_MR``, linear term ``b_R - A_RM A_MM^-1 b_M``.

Each remaining factor becomes a ``gtsam.LinearContainerFactor`` anchored at the current estimate
``x_hat_R(k)``, where its linear term was evaluated. Its error at a later estimate is that of
``A_p (x_R (-) x_hat_R(k)) - b_p`` (GTSAM's ``LinearContainerFactor::linearize``: ``b`` shifted by
``A_p delta``), with ``A_p`` constant: evaluated at the first estimates (FEJ), or at the estimates
of time ``k`` (STANDARD), which is the inconsistency FEJ removes.

Before eliminating, ``x_M`` must be determined by its factors: the information block ``H_MM`` is
tested with a diagonally scaled Cholesky (a pivot below ``rank_tol`` relative to its diagonal
means a direction of ``x_M`` that no factor fixes); the error names the keys.
"""
from __future__ import annotations

import gtsam
import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from fejgraph.errors import UnderconstrainedError, key_name
from fejgraph.gtsam_smoothers import gtsam_errors

__all__ = ["check_determined", "eliminate_to_priors", "schur_prior", "RANK_TOL", "SCHUR_MAX_KEYS"]

#: blankets of at most this many keys are marginalized densely (GTSAM's Python HessianFactor
#: constructors take at most three keys); larger ones by GTSAM's partial elimination
SCHUR_MAX_KEYS = 3

#: relative Cholesky pivot of the diagonally scaled ``H_MM`` below which ``x_M`` is under-constrained
RANK_TOL = 1e-12


def _check_block(H_MM: np.ndarray, keys_M, rank_tol: float) -> None:
    d = np.sqrt(np.maximum(np.diag(H_MM), 0.0))
    bad = not np.all(d > 0.0)
    if not bad:
        bad = bool(np.any(_cholesky_pivots(H_MM / np.outer(d, d)) <= rank_tol))
    if bad:
        names = ", ".join(key_name(k) for k in keys_M)
        raise UnderconstrainedError(f"marginalized states are under-constrained (information of x_M singular) "
                                    f"among: {names}", tuple(keys_M))


def schur_prior(H: np.ndarray, g: np.ndarray, keys_M, keys_R, dims: dict, values: gtsam.Values,
                rank_tol: float = RANK_TOL):
    """Dense marginalization of the leading ``keys_M`` block of ``(H, g)`` (Dong-Si & Mourikis eq. 11-12):
    ``H_p = H_RR - H_RM H_MM^-1 H_MR``, ``g_p = g_R - H_RM H_MM^-1 g_M``, as one ``LinearContainerFactor``
    over ``keys_R`` (at most three keys) anchored at ``values``; raises if ``x_M`` is under-determined."""
    dm = sum(dims[k] for k in keys_M)
    if not dm:
        return []
    H_MM = H[:dm, :dm]
    # one Cholesky for the test and the solve: the pivots of the diagonally scaled H_MM are
    # L_jj^2 / H_jj (the scaling multiplies L's rows by 1/sqrt(H_jj))
    c, info = dpotrf(H_MM, lower=0, clean=1)
    diag = np.diagonal(H_MM)
    if info != 0 or not np.all(diag > 0) or np.any(np.diagonal(c) ** 2 <= rank_tol * diag):
        _check_block(H_MM, keys_M, rank_tol)     # names the keys (raises)
        names = ", ".join(key_name(k) for k in keys_M)
        raise UnderconstrainedError(f"marginalized states are under-constrained (a Cholesky pivot of x_M's "
                                    f"information <= {rank_tol:g} relative to its diagonal) among: {names}",
                                    tuple(keys_M))
    if not keys_R:
        return []
    X, _ = dpotrs(c, np.column_stack([H[:dm, dm:], g[:dm]]), lower=0)
    Hp = H[dm:, dm:] - H[dm:, :dm] @ X[:, :-1]
    gp = g[dm:] - H[dm:, :dm] @ X[:, -1]
    Hp = 0.5 * (Hp + Hp.T)
    blocks, o = [], 0
    for k in keys_R:
        blocks.append(slice(o, o + dims[k]))
        o += dims[k]
    if len(keys_R) == 1:
        f = gtsam.HessianFactor(keys_R[0], Hp, gp, 0.0)
    elif len(keys_R) == 2:
        a, b = blocks
        f = gtsam.HessianFactor(keys_R[0], keys_R[1], Hp[a, a], Hp[a, b], gp[a], Hp[b, b], gp[b], 0.0)
    else:
        a, b, e = blocks
        f = gtsam.HessianFactor(keys_R[0], keys_R[1], keys_R[2], Hp[a, a], Hp[a, b], Hp[a, e], gp[a],
                                Hp[b, b], Hp[b, e], gp[b], Hp[e, e], gp[e], 0.0)
    return [gtsam.LinearContainerFactor(f, values.extract(list(keys_R)))]


def check_determined(lin: gtsam.GaussianFactorGraph, keys_M, dims: dict, rank_tol: float = RANK_TOL) -> None:
    """Raise :class:`UnderconstrainedError` if the information of ``keys_M`` in ``lin`` is singular."""
    mset = set(keys_M)
    order = gtsam.Ordering()
    for k in keys_M:
        order.push_back(k)
    for k in list(lin.keyVector()):
        if int(k) not in mset:
            order.push_back(int(k))
    dm = sum(dims[k] for k in keys_M)
    _check_block(lin.augmentedHessian(order)[:dm, :dm], keys_M, rank_tol)


def _cholesky_pivots(S: np.ndarray) -> np.ndarray:
    """Pivots ``L_jj^2`` of the Cholesky factorization of ``S`` (all zero when it fails)."""
    c, info = dpotrf(S, lower=0, clean=0)
    if info != 0:
        return np.zeros(S.shape[0])
    return np.diagonal(c) ** 2


def eliminate_to_priors(lin: gtsam.GaussianFactorGraph, keys_M, values: gtsam.Values, qr: bool = False) -> list:
    """``x_M`` eliminated from ``lin``: the remaining factors combined into one ``LinearContainerFactor`` on
    ``x_R``, anchored at ``values`` (the linear-term corrections on ``x_R`` alone are folded in with it).
    ``qr``: eliminate by Householder QR (``lin`` all Jacobian factors); the prior is then a Jacobian factor."""
    order = gtsam.Ordering()
    for k in keys_M:
        order.push_back(k)
    with gtsam_errors():
        _, rem = (lin.eliminatePartialMultifrontal(order, gtsam.EliminateQR) if qr
                  else lin.eliminatePartialMultifrontal(order))
    kept = gtsam.GaussianFactorGraph()
    for i in range(rem.size()):
        f = rem.at(i)
        if f is not None and not f.empty():
            kept.push_back(f)
    if not kept.size():
        return []
    if kept.size() == 1:
        f = kept.at(0)
    elif qr:
        f = gtsam.JacobianFactor(kept)
    else:
        f = gtsam.HessianFactor(kept)
    return [gtsam.LinearContainerFactor(f, values.extract([int(k) for k in f.keys()]))]
