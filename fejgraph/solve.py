"""The normal equations in block form, solved by a Schur complement on landmarks (the classic BA reduction).

Free Point3 keys that touch only kernel factors with a single point column (no
prior, no native factor) are *eliminable*: their information ``C`` is
block-diagonal. With ``H = [[S, W], [W^T, C]]`` (``S`` over the reduced keys:
poses, velocities, biases, landmarks in priors) the reduced system is
``S - W C^-1 W^T``, solved by dense Cholesky:
``(S - W C^-1 W^T) dx_R = -(g_R - W C^-1 g_E)``, ``dx_E = -C^-1 (g_E + W^T dx_R)``.
``(S - W C^-1 W^T)^-1`` is the marginal covariance of the reduced keys.

Everything is accumulated from per-factor blocks with vectorized scatter-adds;
no sparse matrix is formed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla


class NotPositiveDefinite(RuntimeError):
    pass


class BlockSystem:
    """Accumulates ``H = J^T J`` and ``g = J^T e`` over ``n_r`` reduced columns and ``n_e`` landmarks.

    Column offsets follow one convention: ``0 <= off < n_r`` is a reduced column,
    ``off >= n_r`` is landmark ``(off - n_r) // 3``, ``off < 0`` is a frozen key.
    """

    def __init__(self, n_r: int, n_e: int):
        self.n_r, self.n_e = n_r, n_e
        self.S = np.zeros((n_r, n_r))
        self.g_r = np.zeros(n_r)
        self.C = np.zeros((n_e, 3, 3))
        self.g_e = np.zeros((n_e, 3))
        self.cost = 0.0
        self._s_idx, self._s_val = [], []
        self._w_e, self._w_rows, self._w_blk = [], [], []

    # ------------------------------------------------------------ accumulation
    def add_blocks(self, offsets: np.ndarray, e: np.ndarray, H: list[np.ndarray]) -> None:
        """Factors with column offsets (N, k), whitened errors (N, m) and Jacobians [(N, m, d_a)]."""
        self.cost += float(np.einsum("ij,ij->", e, e))
        n_r = self.n_r
        HT = [np.swapaxes(h, 1, 2) for h in H]
        for a, Ha in enumerate(H):
            oa, da = offsets[:, a], Ha.shape[2]
            red_a, elim_a = (oa >= 0) & (oa < n_r), oa >= n_r
            if not (red_a.any() or elim_a.any()):
                continue
            ga = (HT[a] @ e[:, :, None])[:, :, 0]
            if red_a.any():
                self._scatter_g(oa[red_a], ga[red_a])
            if elim_a.any():
                li = (oa[elim_a] - n_r) // 3
                self.g_e += np.bincount(np.repeat(li * 3, 3) + np.tile(np.arange(3), len(li)), ga[elim_a].ravel(),
                                        minlength=3 * self.n_e).reshape(-1, 3)
                blk = HT[a][elim_a] @ Ha[elim_a]
                self.C += np.bincount(np.repeat(li, 9) * 9 + np.tile(np.arange(9), len(li)), blk.ravel(),
                                      minlength=9 * self.n_e).reshape(-1, 3, 3)
            for b, Hb in enumerate(H):
                if b == a:
                    if red_a.any():
                        self._scatter_s(oa[red_a], oa[red_a], HT[a][red_a] @ Ha[red_a])
                    continue
                ob, db = offsets[:, b], Hb.shape[2]
                red_b, elim_b = (ob >= 0) & (ob < n_r), ob >= n_r
                both = red_a & red_b
                if both.any():
                    self._scatter_s(oa[both], ob[both], HT[a][both] @ Hb[both])
                cross = red_a & elim_b
                if cross.any():
                    W = HT[a][cross] @ Hb[cross]  # (M, d_a, 3)
                    rows = oa[cross][:, None] + np.arange(da)
                    if da < 6:  # pad to six rows pointing at a dummy column n_r
                        W = np.concatenate([W, np.zeros((len(W), 6 - da, 3))], axis=1)
                        rows = np.concatenate([rows, np.full((len(rows), 6 - da), n_r)], axis=1)
                    self._w_e.append((ob[cross] - n_r) // 3)
                    self._w_rows.append(rows)
                    self._w_blk.append(W)

    def _scatter_g(self, off: np.ndarray, g: np.ndarray) -> None:
        d = g.shape[1]
        self.g_r += np.bincount((off[:, None] + np.arange(d)).ravel(), g.ravel(), minlength=self.n_r)

    def _scatter_s(self, off_a: np.ndarray, off_b: np.ndarray, blk: np.ndarray) -> None:
        da, db = blk.shape[1], blk.shape[2]
        r = off_a[:, None, None] + np.arange(da)[None, :, None]
        c = off_b[:, None, None] + np.arange(db)[None, None, :]
        self._s_idx.append((r * self.n_r + c).ravel())
        self._s_val.append(blk.ravel())

    def add_dense(self, idx: np.ndarray, A: np.ndarray, e: np.ndarray) -> None:
        """A dense factor on reduced columns ``idx``: rows ``A`` (r, len(idx)), error ``e`` (r,)."""
        self.cost += float(e @ e)
        self.S[np.ix_(idx, idx)] += A.T @ A
        self.g_r[idx] += A.T @ e

    def finalize(self) -> None:
        if self._s_idx:
            self.S += np.bincount(np.concatenate(self._s_idx), np.concatenate(self._s_val),
                                  minlength=self.n_r * self.n_r).reshape(self.n_r, self.n_r)
            self._s_idx, self._s_val = [], []
        if self._w_e:
            e = np.concatenate(self._w_e)
            order = np.argsort(e, kind="stable")
            self.w_e = e[order]
            self.w_rows = np.concatenate(self._w_rows)[order]
            self.w_blk = np.concatenate(self._w_blk)[order]
            counts = np.bincount(self.w_e, minlength=self.n_e)
            starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
            c_of = counts[self.w_e]
            s_of = starts[self.w_e]
            total = int(c_of.sum())
            pi = np.repeat(np.arange(len(self.w_e)), c_of)
            pj = np.repeat(s_of, c_of) + (np.arange(total) - np.repeat(np.cumsum(c_of) - c_of, c_of))
            # keep i <= j only (the Schur term is symmetric); group pairs by (row block, column block)
            upper = pi <= pj
            pi, pj = pi[upper], pj[upper]
            self.pair_diag = pi == pj
            pair_key = self.w_rows[pi, 0] * (self.n_r + 1) + self.w_rows[pj, 0]
            order = np.lexsort((pair_key, ~self.pair_diag))  # diagonal pairs first, then by block pair
            self.pi, self.pj, self.pair_diag = pi[order], pj[order], self.pair_diag[order]
            pk = pair_key[order] * 2 + (~self.pair_diag)
            self.seg = np.concatenate([[0], np.nonzero(np.diff(pk))[0] + 1]) if len(pk) else np.zeros(0, np.int64)
            first = self.seg
            self.seg_diag = self.pair_diag[first]
            self.seg_rows = self.w_rows[self.pi[first]]  # (U, 6)
            self.seg_cols = self.w_rows[self.pj[first]]
        else:
            self.w_e = np.zeros(0, np.int64)
            self.w_rows = np.zeros((0, 6), np.int64)
            self.w_blk = np.zeros((0, 6, 3))
            self.pi = self.pj = self.seg = np.zeros(0, np.int64)
            self.seg_diag = np.zeros(0, bool)
            self.seg_rows = self.seg_cols = np.zeros((0, 6), np.int64)
        self._w_e = self._w_rows = self._w_blk = []

    # ------------------------------------------------------------ solving
    def factorize(self, damping: float = 0.0) -> "ReducedSystem":
        """Damp by ``damping * diag(H)`` and form the Cholesky factor of the reduced system."""
        n_r = self.n_r
        S = self.S.copy()
        C = self.C.copy()
        if damping:
            di = np.arange(n_r)
            S[di, di] += damping * np.maximum(S[di, di], 1e-9)
            d3 = np.arange(3)
            C[:, d3, d3] += damping * np.maximum(C[:, d3, d3], 1e-9)
        Cinv = None
        g_r = self.g_r.copy()
        if self.n_e:
            det = np.linalg.det(C)
            if not np.all(np.abs(det) > 1e-300):
                raise NotPositiveDefinite("singular landmark block (a landmark is unobserved)")
            Cinv = np.linalg.inv(C)
            if len(self.w_e):
                Y = self.w_blk @ Cinv[self.w_e]  # (M, 6, 3)
                blocks = Y[self.pi] @ np.swapaxes(self.w_blk[self.pj], 1, 2)  # (P, 6, 6)
                summed = np.add.reduceat(blocks, self.seg, axis=0)  # (U, 6, 6), one per block pair
                rows = self.seg_rows[:, :, None] * (n_r + 1) + self.seg_cols[:, None, :]
                big = np.bincount(rows.ravel(), summed.ravel(), minlength=(n_r + 1) ** 2).reshape(n_r + 1, n_r + 1)
                off = ~self.seg_diag
                if off.any():  # pairs i < j: add their transposes (i > j)
                    rows_t = self.seg_cols[off][:, :, None] * (n_r + 1) + self.seg_rows[off][:, None, :]
                    big += np.bincount(rows_t.ravel(), np.swapaxes(summed[off], 1, 2).ravel(),
                                       minlength=(n_r + 1) ** 2).reshape(n_r + 1, n_r + 1)
                S -= big[:n_r, :n_r]
                corr = (Y @ self.g_e[self.w_e][:, :, None])[:, :, 0]  # W C^-1 g_E per entry
                g_r -= np.bincount(self.w_rows.ravel(), corr.ravel(), minlength=n_r + 1)[:n_r]
        try:
            cho = sla.cho_factor(S, lower=False, check_finite=False) if n_r else (np.zeros((0, 0)), False)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise NotPositiveDefinite(str(exc)) from exc
        if n_r and not np.all(np.isfinite(cho[0])):
            raise NotPositiveDefinite("non-finite Cholesky factor")
        return ReducedSystem(self, cho, Cinv, g_r)


@dataclass
class ReducedSystem:
    system: BlockSystem
    cho: tuple
    Cinv: np.ndarray | None
    g_r_reduced: np.ndarray

    def solve(self) -> np.ndarray:
        """The step ``dx`` over all columns (reduced first, then landmarks in order)."""
        sysm = self.system
        n_r = sysm.n_r
        dx_r = -sla.cho_solve(self.cho, self.g_r_reduced) if n_r else np.zeros(0)
        if not sysm.n_e:
            return dx_r
        rhs = sysm.g_e.copy()
        if len(sysm.w_e):
            dxp = np.concatenate([dx_r, [0.0]])
            wt = (np.swapaxes(sysm.w_blk, 1, 2) @ dxp[sysm.w_rows][:, :, None])[:, :, 0]  # W^T dx_R per entry
            rhs += np.bincount(np.repeat(sysm.w_e * 3, 3) + np.tile(np.arange(3), len(sysm.w_e)), wt.ravel(),
                               minlength=3 * sysm.n_e).reshape(-1, 3)
        dx_e = -(self.Cinv @ rhs[:, :, None])[:, :, 0]
        return np.concatenate([dx_r, dx_e.ravel()])

    def reduced_inverse_columns(self, local_idx: np.ndarray) -> np.ndarray:
        """Columns of the inverse reduced system (marginal covariance of reduced keys)."""
        E = np.zeros((self.system.n_r, len(local_idx)))
        E[local_idx, np.arange(len(local_idx))] = 1.0
        return sla.cho_solve(self.cho, E)

    def landmark_covariance(self, e: int) -> np.ndarray:
        """``C_e^-1 + C_e^-1 W_e^T Sred^-1 W_e C_e^-1`` for eliminated landmark ``e``."""
        sysm = self.system
        Ci = self.Cinv[e]
        sel = np.nonzero(sysm.w_e == e)[0]
        if not len(sel):
            return Ci
        rows = sysm.w_rows[sel].ravel()
        W = sysm.w_blk[sel].reshape(-1, 3)  # stacked (6k, 3)
        keep = rows < sysm.n_r
        rows, W = rows[keep], W[keep]
        Sinv = self.reduced_inverse_columns(rows)[rows]
        K = W @ Ci
        return Ci + K.T @ Sinv @ K
