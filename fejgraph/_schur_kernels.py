"""Compiled inner loops of the landmark Schur complement (numba).

For each eliminable landmark ``e`` with coupling blocks ``W_i`` (6x3, one per observing
reduced key, rows ``r_i``) the reduced system loses ``W_i C_e^-1 W_j^T`` at ``(r_i, r_j)``
and the reduced gradient loses ``W_i C_e^-1 g_e``. Row index ``n_r`` is a dummy row for
keys of dimension below six (its entries are discarded).
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def schur_subtract(S, g_r, Cinv, g_e, w_rows, w_blk, starts, counts):  # pragma: no cover - compiled
    n_r = S.shape[0]
    n_e = starts.shape[0]
    Y = np.empty((6, 3))
    for e in range(n_e):
        s0 = starts[e]
        k = counts[e]
        if k == 0:
            continue
        Ce = Cinv[e]
        ge = g_e[e]
        for ii in range(k):
            i = s0 + ii
            Wi = w_blk[i]
            for a in range(6):
                for c in range(3):
                    acc = 0.0
                    for d in range(3):
                        acc += Wi[a, d] * Ce[d, c]
                    Y[a, c] = acc
            ri = w_rows[i]
            for a in range(6):
                ra = ri[a]
                if ra >= n_r:
                    continue
                g_r[ra] -= Y[a, 0] * ge[0] + Y[a, 1] * ge[1] + Y[a, 2] * ge[2]
            for jj in range(ii, k):
                j = s0 + jj
                Wj = w_blk[j]
                rj = w_rows[j]
                for a in range(6):
                    ra = ri[a]
                    if ra >= n_r:
                        continue
                    for b in range(6):
                        rb = rj[b]
                        if rb >= n_r:
                            continue
                        v = Y[a, 0] * Wj[b, 0] + Y[a, 1] * Wj[b, 1] + Y[a, 2] * Wj[b, 2]
                        S[ra, rb] -= v
                        if jj != ii:
                            S[rb, ra] -= v


@njit(cache=True)
def back_substitute(dx_e, Cinv, g_e, dx_r, w_e, w_rows, w_blk):  # pragma: no cover - compiled
    """``dx_e = -C^-1 (g_e + sum_i W_i^T dx_r[r_i])``."""
    n_r = dx_r.shape[0]
    rhs = g_e.copy()
    for i in range(w_e.shape[0]):
        e = w_e[i]
        for a in range(6):
            ra = w_rows[i, a]
            if ra >= n_r:
                continue
            x = dx_r[ra]
            for c in range(3):
                rhs[e, c] += w_blk[i, a, c] * x
    for e in range(rhs.shape[0]):
        for c in range(3):
            acc = 0.0
            for d in range(3):
                acc += Cinv[e, c, d] * rhs[e, d]
            dx_e[e, c] = -acc


@njit(cache=True)
def scatter_blocks(S, off_a, off_b, blk):  # pragma: no cover - compiled
    """``S[off_a[n] + i, off_b[n] + j] += blk[n, i, j]``."""
    for n in range(blk.shape[0]):
        ra, rb = off_a[n], off_b[n]
        for i in range(blk.shape[1]):
            for j in range(blk.shape[2]):
                S[ra + i, rb + j] += blk[n, i, j]


@njit(cache=True)
def accumulate_pose_point(S, g_r, C, g_e, off_p, off_l, e, Hp, Hl, n_r, w_e, w_rows, w_blk):  # pragma: no cover
    """Normal-equation blocks of (pose, point) factors; returns the number of coupling entries written.

    Pose offsets are reduced (``0 <= o < n_r``) or frozen (``< 0``); point offsets reduced,
    eliminable (``>= n_r``, landmark ``(o - n_r) // 3``) or frozen.
    """
    N, m = e.shape
    cnt = 0
    HpHp = np.empty((6, 6))
    HpHl = np.empty((6, 3))
    HlHl = np.empty((3, 3))
    gp = np.empty(6)
    gl = np.empty(3)
    for n in range(N):
        op, ol = off_p[n], off_l[n]
        for i in range(6):
            acc = 0.0
            for r in range(m):
                acc += Hp[n, r, i] * e[n, r]
            gp[i] = acc
            for j in range(6):
                acc = 0.0
                for r in range(m):
                    acc += Hp[n, r, i] * Hp[n, r, j]
                HpHp[i, j] = acc
            for j in range(3):
                acc = 0.0
                for r in range(m):
                    acc += Hp[n, r, i] * Hl[n, r, j]
                HpHl[i, j] = acc
        for i in range(3):
            acc = 0.0
            for r in range(m):
                acc += Hl[n, r, i] * e[n, r]
            gl[i] = acc
            for j in range(3):
                acc = 0.0
                for r in range(m):
                    acc += Hl[n, r, i] * Hl[n, r, j]
                HlHl[i, j] = acc
        pose_red = op >= 0 and op < n_r
        if pose_red:
            for i in range(6):
                g_r[op + i] += gp[i]
                for j in range(6):
                    S[op + i, op + j] += HpHp[i, j]
        if ol >= n_r:
            le = (ol - n_r) // 3
            for i in range(3):
                g_e[le, i] += gl[i]
                for j in range(3):
                    C[le, i, j] += HlHl[i, j]
            if pose_red:
                w_e[cnt] = le
                for i in range(6):
                    w_rows[cnt, i] = op + i
                    for j in range(3):
                        w_blk[cnt, i, j] = HpHl[i, j]
                cnt += 1
        elif ol >= 0:
            for i in range(3):
                g_r[ol + i] += gl[i]
                for j in range(3):
                    S[ol + i, ol + j] += HlHl[i, j]
            if pose_red:
                for i in range(6):
                    for j in range(3):
                        S[op + i, ol + j] += HpHl[i, j]
                        S[ol + j, op + i] += HpHl[i, j]
    return cnt


@njit(cache=True)
def accumulate_dense(S, g_r, cols, J, e):  # pragma: no cover - compiled
    """Normal-equation terms of factors on reduced columns only: ``S[c_i, c_j] += sum_r J[n, r, i] J[n, r, j]``
    and ``g_r[c_i] += sum_r J[n, r, i] e[n, r]`` with ``c = cols[n]`` (``< 0``: frozen, skipped)."""
    N, m, D = J.shape
    for n in range(N):
        for i in range(D):
            ci = cols[n, i]
            if ci < 0:
                continue
            acc = 0.0
            for r in range(m):
                acc += J[n, r, i] * e[n, r]
            g_r[ci] += acc
            for j in range(i, D):
                cj = cols[n, j]
                if cj < 0:
                    continue
                acc = 0.0
                for r in range(m):
                    acc += J[n, r, i] * J[n, r, j]
                S[ci, cj] += acc
                if j != i:
                    S[cj, ci] += acc


@njit(cache=True)
def whiten_rows(W, e, H0, H1):  # pragma: no cover - compiled
    """``W e``, ``W H0``, ``W H1`` per factor (W (N, m, m), e (N, m), H (N, m, d))."""
    N, m = e.shape
    d0, d1 = H0.shape[2], H1.shape[2]
    e_w = np.empty((N, m))
    G0 = np.empty((N, m, d0))
    G1 = np.empty((N, m, d1))
    for n in range(N):
        for i in range(m):
            acc = 0.0
            for k in range(m):
                acc += W[n, i, k] * e[n, k]
            e_w[n, i] = acc
            for j in range(d0):
                acc = 0.0
                for k in range(m):
                    acc += W[n, i, k] * H0[n, k, j]
                G0[n, i, j] = acc
            for j in range(d1):
                acc = 0.0
                for k in range(m):
                    acc += W[n, i, k] * H1[n, k, j]
                G1[n, i, j] = acc
    return e_w, G0, G1


@njit(cache=True)
def whiten_errors(W, e):  # pragma: no cover - compiled
    """``W e`` per factor (W (N, m, m), e (N, m)): the ``e_w`` of :func:`whiten_rows` without Jacobians.

    The same sums in the same order as numpy's ``(W @ e[:, :, None])[:, :, 0]`` for these shapes
    (checked bitwise over whole VINS runs), without its per-call overhead.
    """
    N, m = e.shape
    e_w = np.empty((N, m))
    for n in range(N):
        for i in range(m):
            acc = 0.0
            for k in range(m):
                acc += W[n, i, k] * e[n, k]
            e_w[n, i] = acc
    return e_w
