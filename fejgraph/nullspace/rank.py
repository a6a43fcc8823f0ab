"""Numerical rank of stacked whitened Jacobians, and how far analytic directions lie in their nullspace.

``rank(A) = rank(J)`` for ``A = J^T J``, so the rank is taken from ``J`` by column-pivoted QR (never
from the normal equations: Cholesky squares the conditioning and blurs the gap between null and weak
directions). The tolerance is relative to the largest ``|R_ii|``; the gap ``|R_rr| / |R_{r+1,r+1}|``
(last kept over first dropped diagonal) tells how clean the decision is.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
import scipy.linalg

__all__ = ["DEFAULT_RTOL", "RankResult", "NullspaceReport", "stack_jacobian", "numerical_rank", "nullspace_report"]

#: Rank tolerance relative to the largest |R_ii| of the pivoted QR.
DEFAULT_RTOL = 1e-9


def stack_jacobian(blocks, key_dims: Mapping[int, int], ordering: Sequence[int]) -> np.ndarray:
    """Stack whitened Jacobian blocks into one dense ``J`` with columns in ``ordering``.

    Each block is either a mapping ``{key: (m, d_key) array}`` (one factor) or a tuple
    ``(keys, H)`` of an ``(N, n_keys)`` key array and a list of ``(N, m, d_k)`` arrays (N factors
    of one type, the batched kernels' layout). Rows must already be whitened.
    """
    offs, D = {}, 0
    for k in ordering:
        offs[k] = D
        D += int(key_dims[k])

    def col(k):
        if k not in offs:
            raise KeyError(f"key {gtsam.DefaultKeyFormatter(int(k))} of a Jacobian block is not in the ordering")
        return offs[k]

    parts = []
    for blk in blocks:
        if isinstance(blk, Mapping):
            H0 = next(iter(blk.values()))
            Jb = np.zeros((H0.shape[0], D))
            for k, H in blk.items():
                d = int(key_dims[k])
                if H.shape != (H0.shape[0], d):
                    raise ValueError(f"block of key {gtsam.DefaultKeyFormatter(int(k))} has shape {H.shape}, "
                                     f"expected {(H0.shape[0], d)}")
                Jb[:, col(k):col(k) + d] += H
            parts.append(Jb)
        else:
            keys, Hs = blk
            keys = np.asarray(keys, dtype=np.int64).reshape(len(Hs[0]), -1)
            N, m = Hs[0].shape[:2]
            Jb = np.zeros((N, m, D))
            n_idx = np.arange(N)[:, None, None]
            m_idx = np.arange(m)[None, :, None]
            for j, H in enumerate(Hs):
                d = H.shape[2]
                start = np.array([col(int(k)) for k in keys[:, j]])
                Jb[n_idx, m_idx, (start[:, None] + np.arange(d))[:, None, :]] += H
            parts.append(Jb.reshape(N * m, D))
    return np.vstack(parts) if parts else np.zeros((0, D))


@dataclass
class RankResult:
    """Numerical rank of ``J`` from column-pivoted QR ``J P = Q R``.

    ``diag`` holds ``|R_ii|`` (non-increasing, padded with zeros to the column count),
    ``rank = #{i : |R_ii| > rtol |R_00|}``, ``gap = |R_{r-1}| / |R_r|`` (inf when nothing is dropped
    or the first dropped diagonal is exactly 0).
    """

    rank: int
    n_cols: int
    rtol: float
    tol: float
    scale: float
    gap: float
    last_kept: float      # |R_{r-1}| / |R_00|
    first_dropped: float  # |R_r| / |R_00|
    diag: np.ndarray = field(repr=False)

    @property
    def nullity(self) -> int:
        return self.n_cols - self.rank


def numerical_rank(J: np.ndarray, rtol: float = DEFAULT_RTOL) -> RankResult:
    """Rank of ``J`` by column-pivoted Householder QR (``scipy.linalg.qr(pivoting=True)``)."""
    J = np.asarray(J, dtype=float)
    n = J.shape[1]
    if J.shape[0] == 0 or n == 0:
        return RankResult(0, n, rtol, 0.0, 0.0, np.inf, 0.0, 0.0, np.zeros(n))
    R, _ = scipy.linalg.qr(J, mode="r", pivoting=True)
    d = np.zeros(n)
    k = min(R.shape)
    d[:k] = np.abs(np.diag(R[:k, :k]))
    scale = float(d[0])
    tol = rtol * scale
    rank = int(np.sum(d > tol))
    if scale == 0.0:
        return RankResult(0, n, rtol, tol, scale, np.inf, 0.0, 0.0, d)
    last = d[rank - 1] / scale if rank > 0 else np.inf
    first = d[rank] / scale if rank < n else 0.0
    gap = (last / first) if first > 0 else np.inf
    return RankResult(rank, n, rtol, tol, scale, float(gap), float(last), float(first), d)


@dataclass
class NullspaceReport:
    """Rank, nullity and the analytic directions' residuals for one ``J``.

    ``residual_norms[name] = max_i ||J n_i|| / ||n_i||`` over the columns of that direction set,
    ``relative_residuals[name]`` the same divided by ``||J||_2``; ``in_nullspace[name]`` the
    dimension of ``span(N_name)`` inside the numerical nullspace (singular values of ``J Q_N``,
    ``Q_N`` an orthonormal basis, below ``rtol ||J||_2``); ``analytic_in_nullspace`` the same for
    all directions together; ``rank_svd`` the count of singular values above ``rtol s_max``, a
    cross-check of the QR rank.
    """

    dim: int
    rank: int
    nullity: int
    rank_svd: int
    gap: float
    rtol: float
    last_kept: float
    first_dropped: float
    residual_norms: dict
    relative_residuals: dict
    in_nullspace: dict
    analytic_in_nullspace: int

    def as_dict(self) -> dict:
        f = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731  (JSON: no inf)
        return {"dim": self.dim, "rank": self.rank, "nullity": self.nullity, "rank_svd": self.rank_svd,
                "gap": f(self.gap),
                "rtol": self.rtol, "last_kept_rel": f(self.last_kept), "first_dropped_rel": f(self.first_dropped),
                "residual_norms": {k: f(v) for k, v in self.residual_norms.items()},
                "relative_residuals": {k: f(v) for k, v in self.relative_residuals.items()},
                "in_nullspace": dict(self.in_nullspace), "analytic_in_nullspace": self.analytic_in_nullspace}


def nullspace_report(J: np.ndarray, N_analytic: Mapping[str, np.ndarray], rtol: float = DEFAULT_RTOL) -> NullspaceReport:
    """Rank of ``J`` (pivoted QR) and ``||J n|| / ||n||`` for each analytic direction set ((D,) or (D, k))."""
    J = np.asarray(J, dtype=float)
    rr = numerical_rank(J, rtol)
    s = np.linalg.svd(J, compute_uv=False) if J.size else np.zeros(1)
    norm_J = float(s[0])
    rank_svd = int(np.sum(s > rtol * norm_J)) if norm_J > 0 else 0
    res, rel, inn = {}, {}, {}
    all_cols = []
    for name, N in N_analytic.items():
        N = np.asarray(N, dtype=float).reshape(J.shape[1], -1)
        all_cols.append(N)
        r = np.linalg.norm(J @ N, axis=0) / np.linalg.norm(N, axis=0)
        res[name] = float(r.max())
        rel[name] = res[name] / norm_J if norm_J > 0 else 0.0
        inn[name] = _dim_in_null(J, N, rtol * norm_J)
    total = _dim_in_null(J, np.hstack(all_cols), rtol * norm_J) if all_cols else 0
    return NullspaceReport(J.shape[1], rr.rank, rr.nullity, rank_svd, rr.gap, rtol, rr.last_kept, rr.first_dropped,
                           res, rel, inn, total)


def _dim_in_null(J, N, tol):
    Q, _ = np.linalg.qr(N)
    s = np.linalg.svd(J @ Q, compute_uv=False)
    s = np.concatenate([s, np.zeros(Q.shape[1] - len(s))])
    return int(np.sum(s <= tol))
