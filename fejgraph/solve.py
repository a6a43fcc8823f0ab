"""The normal equations in block form, solved by a Schur complement on landmarks (the classic BA reduction).

Free Point3 keys that touch only kernel factors with a single point column (no
prior, no native factor) are *eliminable*: their information ``C`` is
block-diagonal. With ``H = [[S, W], [W^T, C]]`` (``S`` over the reduced keys:
poses, velocities, biases, landmarks in priors) the reduced system is
``S - W C^-1 W^T``, solved by dense Cholesky:
``(S - W C^-1 W^T) dx_R = -(g_R - W C^-1 g_E)``, ``dx_E = -C^-1 (g_E + W^T dx_R)``.
``(S - W C^-1 W^T)^-1`` is the marginal covariance of the reduced keys.

Everything is accumulated from per-factor blocks with vectorized scatter-adds, and the
Schur loops are compiled (:mod:`fejgraph._schur_kernels`); no sparse matrix is formed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from fejgraph._schur_kernels import (accumulate_dense, accumulate_pose_point, back_substitute, schur_subtract,
                                     scatter_blocks)


class NotPositiveDefinite(RuntimeError):
    pass


def dense_columns(offsets: np.ndarray, dims) -> np.ndarray:
    """System column of every Jacobian column of factors with key offsets ``offsets`` (N, k) and key
    dimensions ``dims`` (k): ``offset + 0 .. dim - 1`` per key, side by side, ``-1`` for a frozen key."""
    return np.concatenate([np.where(offsets[:, a:a + 1] >= 0, offsets[:, a:a + 1] + np.arange(d), -1)
                           for a, d in enumerate(dims)], axis=1)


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
        if len(H) == 2 and H[0].shape[2] == 6 and H[1].shape[2] == 3 and len(e):  # (pose, point): compiled path
            N = len(e)
            w_e, w_rows, w_blk = np.empty(N, np.int64), np.empty((N, 6), np.int64), np.empty((N, 6, 3))
            cnt = accumulate_pose_point(self.S, self.g_r, self.C, self.g_e,
                                        np.ascontiguousarray(offsets[:, 0]), np.ascontiguousarray(offsets[:, 1]),
                                        np.ascontiguousarray(e), np.ascontiguousarray(H[0]), np.ascontiguousarray(H[1]),
                                        n_r, w_e, w_rows, w_blk)
            if cnt:
                self._w_e.append(w_e[:cnt])
                self._w_rows.append(w_rows[:cnt])
                self._w_blk.append(w_blk[:cnt])
            return
        if len(e) and not (offsets >= n_r).any():  # reduced (or frozen) columns only: compiled, one pass per factor
            self._accumulate_dense(dense_columns(offsets, [h.shape[2] for h in H]), np.concatenate(H, axis=2), e)
            return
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

    def add_dense_rows(self, cols: np.ndarray, J: np.ndarray, e: np.ndarray) -> None:
        """Factors on reduced (or frozen) columns only: system columns ``cols`` (N, D) (``-1``: frozen, see
        :func:`dense_columns`), whitened Jacobians ``J`` (N, m, D) and errors ``e`` (N, m).

        What :meth:`add_blocks` does with such factors, for a caller that has the Jacobians of each
        factor in one piece (the blocks of its keys side by side) and its columns already.
        """
        self.cost += float(np.einsum("ij,ij->", e, e))
        if len(e):
            self._accumulate_dense(cols, J, e)

    def _accumulate_dense(self, cols: np.ndarray, J: np.ndarray, e: np.ndarray) -> None:
        accumulate_dense(self.S, self.g_r, np.ascontiguousarray(cols, np.int64), np.ascontiguousarray(J),
                         np.ascontiguousarray(e))

    def _scatter_g(self, off: np.ndarray, g: np.ndarray) -> None:
        d = g.shape[1]
        self.g_r += np.bincount((off[:, None] + np.arange(d)).ravel(), g.ravel(), minlength=self.n_r)

    def _scatter_s(self, off_a: np.ndarray, off_b: np.ndarray, blk: np.ndarray) -> None:
        scatter_blocks(self.S, np.ascontiguousarray(off_a, np.int64), np.ascontiguousarray(off_b, np.int64),
                       np.ascontiguousarray(blk))

    def add_dense(self, idx: np.ndarray, A: np.ndarray, e: np.ndarray, AtA: np.ndarray | None = None) -> None:
        """A dense factor on reduced columns ``idx``: rows ``A`` (r, len(idx)), error ``e`` (r,);
        ``AtA``: ``A^T A`` if the caller has it already."""
        self.cost += float(e @ e)
        AtA = A.T @ A if AtA is None else AtA
        if len(idx) and idx[-1] - idx[0] == len(idx) - 1 and np.all(np.diff(idx) == 1):  # one contiguous block
            sl = slice(int(idx[0]), int(idx[-1]) + 1)
            self.S[sl, sl] += AtA
            self.g_r[sl] += A.T @ e
        else:
            self.S[np.ix_(idx, idx)] += AtA
            self.g_r[idx] += A.T @ e

    def finalize(self, coupling_cache: dict | None = None) -> None:
        """Sort the landmark couplings by landmark (stable) for the Schur loops.

        ``coupling_cache``: a dict the caller keeps while the structure (column offsets) is
        unchanged; the sort order and per-landmark counts are stored there and reused when the
        same couplings (landmarks and rows) come again, as in every iteration on one structure.
        """
        if self._s_idx:
            self.S += np.bincount(np.concatenate(self._s_idx), np.concatenate(self._s_val),
                                  minlength=self.n_r * self.n_r).reshape(self.n_r, self.n_r)
            self._s_idx, self._s_val = [], []
        if self._w_e:
            e = np.concatenate(self._w_e) if len(self._w_e) > 1 else self._w_e[0]
            rows = np.concatenate(self._w_rows) if len(self._w_rows) > 1 else self._w_rows[0]
            hit = None if coupling_cache is None else coupling_cache.get("couplings")
            if hit is None or not (np.array_equal(hit[0], e) and np.array_equal(hit[1], rows)):
                order = np.argsort(e, kind="stable")
                w_e = e[order]
                counts = np.bincount(w_e, minlength=self.n_e).astype(np.int64)
                starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
                hit = (e, rows, order, w_e, rows[order], counts, starts)
                if coupling_cache is not None:
                    coupling_cache["couplings"] = hit
            order, self.w_e, self.w_rows, self.counts, self.starts = hit[2:]
            self.w_blk = (np.concatenate(self._w_blk) if len(self._w_blk) > 1 else self._w_blk[0])[order]
        else:
            self.w_e = np.zeros(0, np.int64)
            self.w_rows = np.zeros((0, 6), np.int64)
            self.w_blk = np.zeros((0, 6, 3))
            self.counts = np.zeros(self.n_e, np.int64)
            self.starts = np.zeros(self.n_e, np.int64)
        self._w_e = self._w_rows = self._w_blk = []

    # ------------------------------------------------------------ solving
    def factorize(self, damping: float = 0.0, identity: bool = False, floor: float = 1e-9) -> "ReducedSystem":
        """Damp by ``damping * max(diag(H), floor)`` (``identity``: by ``damping * I``, GTSAM's default) and
        form the Cholesky factor of the reduced system."""
        n_r = self.n_r
        S = self.S.copy()
        C = self.C.copy()
        if damping:  # on views of the diagonals of the fresh copies (no fancy-indexed gather and scatter)
            dS = S.reshape(-1)[::n_r + 1]
            dC = C.reshape(-1, 9)[:, ::4]
            if identity:
                dS += damping
                dC += damping
            else:
                dS += damping * np.maximum(dS, floor)
                dC += damping * np.maximum(dC, floor)
        Cinv = None
        g_r = self.g_r.copy()
        if self.n_e:
            det = np.linalg.det(C)
            if not np.all(np.abs(det) > 1e-300):
                raise NotPositiveDefinite("singular landmark block (a landmark is unobserved)")
            Cinv = np.linalg.inv(C)
            if len(self.w_e):
                schur_subtract(S, g_r, Cinv, self.g_e, self.w_rows, self.w_blk, self.starts, self.counts)
        try:
            # S is symmetric and ours: hand LAPACK its Fortran-ordered view (the lower triangle of S.T
            # is the upper triangle of S) to factor in place; a C-ordered S costs a transposed copy
            # and twice the time of the factorization itself
            cho = sla.cho_factor(S.T, lower=True, overwrite_a=True, check_finite=False) if n_r else (np.zeros((0, 0)), False)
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
        dx_r = -sla.cho_solve(self.cho, self.g_r_reduced, check_finite=False) if n_r else np.zeros(0)
        if not sysm.n_e:
            return dx_r
        dx_e = np.empty((sysm.n_e, 3))
        back_substitute(dx_e, self.Cinv, sysm.g_e, np.ascontiguousarray(dx_r), sysm.w_e, sysm.w_rows, sysm.w_blk)
        return np.concatenate([dx_r, dx_e.ravel()])

    def reduced_inverse_columns(self, local_idx: np.ndarray) -> np.ndarray:
        """Columns of the inverse reduced system (marginal covariance of reduced keys)."""
        E = np.zeros((self.system.n_r, len(local_idx)))
        E[local_idx, np.arange(len(local_idx))] = 1.0
        return sla.cho_solve(self.cho, E, check_finite=False)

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
