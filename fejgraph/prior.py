"""The marginal prior and its computation by elimination (Dong-Si & Mourikis eq. 11-12; Chen et al. eq. 39-41).

A marginal prior over the Markov blanket ``x_R`` is stored in square-root form
``(A_p, b_p)`` with its linearization point ``x_hat_R(k)``: its whitened error at a
later estimate is ``e_p(x_R) = b_p + A_p (x_R (-) x_hat_R(k))`` and its Jacobian
is the constant ``A_p``. Its information is ``A_p^T A_p`` (eq. 12/40) and its
gradient ``A_p^T b_p`` (eq. 11/39).

Marginalization eliminates the ``x_M`` columns of the stacked whitened
linearization ``[J_M  J_R | e]`` by Householder QR, exactly as GTSAM eliminates a
``JacobianFactor`` (``GaussianFactorGraph.eliminatePartialSequential``): with
``Q^T [J_M J_R e] = [[R_MM R_MR d_M], [0 A_p b_p]]`` the bottom block is the
marginal factor, and ``A_p^T A_p = A_RR - A_RM A_MM^-1 A_MR`` (the Schur complement).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from fejgraph.errors import UnderconstrainedError, key_name


@dataclass
class LinearPrior:
    """Marginal prior ``e = b + A (x (-) x_hat)`` over ``keys`` (whitened, dims in key order)."""

    keys: tuple[int, ...]
    dims: tuple[int, ...]
    A: np.ndarray          # (r, sum(dims))
    b: np.ndarray          # (r,)
    lin_point: dict        # key -> value array x_hat_R(k)
    constant: float = 0.0  # residual no variable explains (in reported errors only, not in the optimizer)

    @property
    def information(self) -> np.ndarray:
        return self.A.T @ self.A

    def column_slices(self) -> list[slice]:
        offs = np.concatenate([[0], np.cumsum(self.dims)])
        return [slice(int(offs[i]), int(offs[i + 1])) for i in range(len(self.dims))]


def eliminate(J_M: np.ndarray, J_R: np.ndarray, e: np.ndarray, keys_M=(), rank_tol: float = 1e-12,
              return_constant: bool = False):
    """Eliminate ``x_M`` from ``|| J_M dM + J_R dR + e ||^2``; return ``(A_p, b_p)`` (and the constant
    residual ``c`` with ``return_constant``: the eliminated cost is ``||A_p dR + b_p||^2 + c`` at its minimum over dM).

    Raises :class:`UnderconstrainedError` naming ``keys_M`` when ``J_M`` is rank deficient
    (``A_MM`` singular: a marginalized state is not determined by its factors): when a pivot of
    the triangle has ``|R_jj| <= rank_tol * ||J_M[:, j]||``. ``|R_jj| / ||a_j||`` is the sine of the
    angle between column ``j`` and the span of the columns before it, so the test does not depend
    on the units or the stiffness of the other variables. (An earlier test, ``|R_jj| < 1e-9
    max(1, max|R|)``, rejected a Gore window whose IMU and vision rows reached 4.5e9 beside a
    well-determined column of norm 55 with pivot 2.4: smallest singular value of ``J_M`` 0.93.
    Since ``||a_j|| <= sqrt(n) max|R|``, every ``J_M`` it accepted passes this one for n < 1e6.)
    """
    dm, dr = J_M.shape[1], J_R.shape[1]
    col_norms = np.linalg.norm(J_M, axis=0)
    n = dm + dr + 1
    # [J_M J_R e] in Fortran order (padded with zero rows so QR yields a full square triangle), factored
    # in place by LAPACK's geqrf: numpy's qr would copy it to Fortran order first
    Ab = np.zeros((max(len(e), n), n), order="F")
    Ab[:len(e), :dm] = J_M
    Ab[:len(e), dm:dm + dr] = J_R
    Ab[:len(e), dm + dr] = e.reshape(-1)
    R = sla.qr(Ab, mode="r", overwrite_a=True, check_finite=False)[0][:n]
    diag = np.abs(np.diag(R[:dm, :dm]))
    if dm and np.any(diag <= rank_tol * col_norms):  # '<=': a zero column fails
        names = ", ".join(key_name(k) for k in keys_M)
        raise UnderconstrainedError(f"marginalized states are under-constrained (A_MM singular) among: {names}", tuple(keys_M))
    A_p = R[dm:dm + dr, dm:dm + dr]
    b_p = R[dm:dm + dr, dm + dr]
    keep = np.abs(A_p).max(axis=1) > 0 if dr else np.zeros(0, bool)
    if return_constant:
        # |r|^2 that no variable explains (row dm + dr of the triangle); kept out of the prior's rows so
        # that it does not enter the optimizer's relative tolerance, but reported in errors (as GTSAM's)
        return A_p[keep], b_p[keep], float(R[dm + dr, dm + dr] ** 2)
    return A_p[keep], b_p[keep]


def schur_complement(J_M: np.ndarray, J_R: np.ndarray, e: np.ndarray):
    """Dense reference (eq. 39-40): ``A_p = A_RR - A_RM A_MM^-1 A_MR``, ``b_p = b_R - A_RM A_MM^-1 b_M``.

    Here ``A = J^T J`` and ``b = J^T e`` (information and gradient form).
    """
    A_MM, A_MR, A_RR = J_M.T @ J_M, J_M.T @ J_R, J_R.T @ J_R
    b_M, b_R = J_M.T @ e, J_R.T @ e
    K = np.linalg.solve(A_MM, np.hstack([A_MR, b_M.reshape(-1, 1)]))
    return A_RR - A_MR.T @ K[:, :-1], b_R - A_MR.T @ K[:, -1]
