"""First-estimate factors as exact Jacobian factors ``(A(x_bar), b(x))``, for QR elimination.

QR needs the FEJ factors in Jacobian form, ``|| A_m dx - b_c ||``, with any number of keys (GTSAM's
Python ``JacobianFactor`` constructor takes at most three). GTSAM's ``LinearContainerFactor`` builds
one: holding ``(A_m, b_m)`` at a linearization point ``L``, its ``linearize(x)`` returns
``(A_m, b_m - A_m (x (-) L))``. With ``delta = A_m^+ (b_m - b_c)`` (least squares, per factor)
and ``L = x (+) (-delta)`` (so that ``x (-) L = delta`` in the type's chart) the result is
``(A_m, b_m - A_m A_m^+ (b_m - b_c))``: ``b_c`` up to its part outside the range of ``A_m``, which is
a constant of the quadratic and changes neither the step nor the information. Per-factor Python
(tens of microseconds): used for the QR paths only (marginalization, large windows).
"""
from __future__ import annotations

import gtsam
import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

__all__ = ["exact_fej_graph"]


def _shift(keys, dims: dict, delta: np.ndarray) -> gtsam.VectorValues:
    out = gtsam.VectorValues()
    o = 0
    for k in keys:
        d = dims[k]
        out.insert(k, -delta[o:o + d])
        o += d
    return out


def _min_norm_solution(A: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``A^+ r``: ``A^T (A A^T)^-1 r`` by Cholesky when ``A`` (wide) has full row rank, else least squares."""
    m, n = A.shape
    if m <= n:
        G = A @ A.T
        c, info = dpotrf(G, lower=0, clean=0)
        if info == 0 and np.all(np.diagonal(c) ** 2 > 1e-12 * np.diagonal(G)):
            return A.T @ dpotrs(c, r, lower=0)[0]
    return np.linalg.lstsq(A, r, rcond=None)[0]


def exact_fej_graph(jm: gtsam.GaussianFactorGraph, jc: gtsam.GaussianFactorGraph, values: gtsam.Values,
                    dims: dict) -> gtsam.GaussianFactorGraph:
    """One Jacobian factor ``(A_m, b_c)`` per factor of ``jm`` (mixed point) / ``jc`` (estimate)."""
    out = gtsam.GaussianFactorGraph()
    for i in range(jm.size()):
        fm = jm.at(i)
        if fm is None:
            continue
        keys = list(fm.keys())
        Am = fm.augmentedJacobian()
        bc = jc.at(i).augmentedJacobian()[:, -1]
        A, bm = Am[:, :-1], Am[:, -1]
        delta = _min_norm_solution(A, bm - bc)
        sub = values.extract(keys)
        anchor = sub.retract(_shift(keys, dims, delta))
        out.push_back(gtsam.LinearContainerFactor(gtsam.JacobianFactor(fm), anchor).linearize(sub))
    return out
