"""Solving the damped normal equations by a Schur complement on landmarks (the classic BA reduction).

Free Point3 keys that touch only kernel factors with a single point column (no
prior, no native factor) have a block-diagonal information ``C``; with
``H = [[A, B], [B^T, C]]`` the reduced system is ``S = A - B C^-1 B^T``,
``S dx_R = -(g_R - B C^-1 g_E)``, ``dx_E = -C^-1 (g_E + B^T dx_R)``; ``S`` is dense
and solved by Cholesky. ``S^-1`` is the marginal covariance of the reduced keys.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp


class NotPositiveDefinite(RuntimeError):
    pass


@dataclass
class ReducedSystem:
    """Cholesky of the reduced system, and what is needed to back-substitute the landmarks."""

    cho: tuple
    R_idx: np.ndarray
    E_idx: np.ndarray
    Cinv: sp.csr_matrix | None
    B: sp.csr_matrix | None
    dim: int

    def solve(self, g: np.ndarray) -> np.ndarray:
        gR, gE = g[self.R_idx], g[self.E_idx]
        if self.B is not None:
            gR = gR - self.B @ (self.Cinv @ gE)
        dxR = -sla.cho_solve(self.cho, gR) if len(self.R_idx) else np.zeros(0)
        dx = np.zeros(self.dim)
        dx[self.R_idx] = dxR
        if self.B is not None:
            dx[self.E_idx] = -(self.Cinv @ (gE + self.B.T @ dxR))
        return dx

    def reduced_inverse_columns(self, local_idx: np.ndarray) -> np.ndarray:
        """Columns of ``S^-1`` (indices into the reduced ordering)."""
        E = np.zeros((len(self.R_idx), len(local_idx)))
        E[local_idx, np.arange(len(local_idx))] = 1.0
        return sla.cho_solve(self.cho, E)


def factorize(H: sp.spmatrix, elim_blocks: np.ndarray, damping: float = 0.0) -> ReducedSystem:
    """Damp ``H`` by ``damping * diag(H)`` and factorize via the landmark Schur complement.

    ``elim_blocks``: (n, 3) global indices of the eliminable landmarks' columns.
    Raises :class:`NotPositiveDefinite` when the reduced system is not positive definite.
    """
    dim = H.shape[0]
    H = H.tocsr()
    if damping:
        d = H.diagonal()
        H = H + sp.diags(damping * np.maximum(d, 1e-9))
    E_idx = elim_blocks.ravel()
    mask = np.ones(dim, bool)
    mask[E_idx] = False
    R_idx = np.nonzero(mask)[0]
    A = H[R_idx][:, R_idx].toarray()
    Cinv = B = None
    if len(E_idx):
        HE = H[E_idx]
        C = HE[:, E_idx].tocoo()
        n = len(elim_blocks)
        blocks = np.zeros((n, 3, 3))
        same = (C.row // 3) == (C.col // 3)
        blocks[C.row[same] // 3, C.row[same] % 3, C.col[same] % 3] = C.data[same]
        try:
            inv = np.linalg.inv(blocks)
        except np.linalg.LinAlgError as exc:
            raise NotPositiveDefinite(f"singular landmark block: {exc}") from exc
        if not np.all(np.isfinite(inv)):
            raise NotPositiveDefinite("singular landmark block")
        r = np.repeat(np.arange(3 * n), 3)
        c = (np.arange(3 * n) // 3 * 3)[:, None] + np.arange(3)[None, :]
        Cinv = sp.csr_matrix((inv.reshape(n, 3, 3).reshape(-1), (r, c.ravel())), shape=(3 * n, 3 * n))
        B = HE[:, R_idx].T.tocsr()
        A -= (B @ Cinv @ B.T).toarray()
    try:
        cho = sla.cho_factor(A, lower=False, check_finite=False) if len(R_idx) else (np.zeros((0, 0)), False)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NotPositiveDefinite(str(exc)) from exc
    if len(R_idx) and not np.all(np.isfinite(cho[0])):
        raise NotPositiveDefinite("non-finite Cholesky factor")
    return ReducedSystem(cho, R_idx, E_idx, Cinv, B, dim)
