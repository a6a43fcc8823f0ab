"""The compiled Schur loops (fejgraph._schur_kernels) against numpy written from their docstrings,
on random seeded inputs (reduced keys of dimension 6 and 3, frozen keys, the dummy row ``n_r``)."""
import numpy as np
import pytest

from fejgraph._schur_kernels import (accumulate_dense, accumulate_pose_point, back_substitute, scatter_blocks,
                                     schur_subtract, whiten_errors, whiten_rows)


def _spd(rng, n, k):
    A = rng.normal(size=(k, n, n))
    return A @ np.swapaxes(A, 1, 2) + n * np.eye(n)


def _couplings(rng, n_r, n_e, per_landmark=3):
    """Coupling entries (landmark, six rows, 6x3 block) sorted by landmark, with short keys padded to ``n_r``."""
    w_e, rows, blk = [], [], []
    for e in range(n_e):
        for _ in range(per_landmark if e % 4 else 0):   # every fourth landmark has no coupling
            d = 6 if rng.random() < 0.7 else 3
            o = int(rng.integers(0, n_r - d + 1))
            r = np.r_[o + np.arange(d), np.full(6 - d, n_r)]
            b = rng.normal(size=(6, 3))
            b[d:] = rng.normal(size=(6 - d, 3))           # entries of the dummy row must be ignored
            w_e.append(e), rows.append(r), blk.append(b)
    counts = np.bincount(w_e, minlength=n_e).astype(np.int64)
    starts = np.r_[0, np.cumsum(counts)[:-1]].astype(np.int64)
    return np.array(w_e, np.int64), np.array(rows, np.int64), np.array(blk), starts, counts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_schur_subtract_is_the_landmark_schur_complement(seed):
    rng = np.random.default_rng(seed)
    n_r, n_e = 20, 9
    w_e, rows, blk, starts, counts = _couplings(rng, n_r, n_e)
    Cinv, g_e = np.linalg.inv(_spd(rng, 3, n_e)), rng.normal(size=(n_e, 3))
    S0, g0 = rng.normal(size=(n_r, n_r)), rng.normal(size=n_r)
    S, g = S0.copy(), g0.copy()
    schur_subtract(S, g, Cinv, g_e, rows, blk, starts, counts)
    W = np.zeros((n_r + 1, 3 * n_e))                    # dense coupling, the dummy row last
    for e, r, b in zip(w_e, rows, blk):
        np.add.at(W, (r[:, None], 3 * e + np.arange(3)), b)
    W = W[:n_r]
    Ci = np.zeros((3 * n_e, 3 * n_e))
    for e in range(n_e):
        Ci[3 * e:3 * e + 3, 3 * e:3 * e + 3] = Cinv[e]
    np.testing.assert_allclose(S, S0 - W @ Ci @ W.T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, g0 - W @ Ci @ g_e.ravel(), rtol=1e-12, atol=1e-12)


def test_back_substitute_solves_for_the_landmarks():
    rng = np.random.default_rng(3)
    n_r, n_e = 15, 6
    w_e, rows, blk, _, _ = _couplings(rng, n_r, n_e)
    Cinv, g_e, dx_r = np.linalg.inv(_spd(rng, 3, n_e)), rng.normal(size=(n_e, 3)), rng.normal(size=n_r)
    dx_e = np.empty((n_e, 3))
    back_substitute(dx_e, Cinv, g_e, dx_r, w_e, rows, blk)
    rhs = g_e.copy()
    for e, r, b in zip(w_e, rows, blk):
        keep = r < n_r
        rhs[e] += b[keep].T @ dx_r[r[keep]]
    np.testing.assert_allclose(dx_e, -np.einsum("eij,ej->ei", Cinv, rhs), rtol=1e-12, atol=1e-13)


def test_scatter_blocks_adds_every_block_at_its_offsets():
    rng = np.random.default_rng(4)
    S = np.zeros((12, 12))
    off_a, off_b = np.array([0, 3, 3, 6], np.int64), np.array([3, 3, 0, 6], np.int64)
    blk = rng.normal(size=(4, 3, 3))
    scatter_blocks(S, off_a, off_b, blk)
    ref = np.zeros((12, 12))
    for a, b, x in zip(off_a, off_b, blk):
        ref[a:a + 3, b:b + 3] += x
    np.testing.assert_array_equal(S, ref)


@pytest.mark.parametrize("seed", [5, 6])
def test_accumulate_pose_point_equals_the_dense_normal_equations(seed):
    """Poses reduced or frozen; points reduced, eliminable or frozen: ``H = J^T J``, ``g = J^T e`` over the
    columns each key has, and the couplings of reduced poses with eliminable points."""
    rng = np.random.default_rng(seed)
    n_pose, n_red_pts, n_e, N, m = 4, 2, 3, 40, 2
    n_r = 6 * n_pose + 3 * n_red_pts
    off_p = np.where(rng.random(N) < 0.15, -1, 6 * rng.integers(0, n_pose, N)).astype(np.int64)
    kind = rng.integers(0, 3, N)                          # 0: reduced point, 1: eliminable, 2: frozen
    off_l = np.where(kind == 0, 6 * n_pose + 3 * rng.integers(0, n_red_pts, N),
                     np.where(kind == 1, n_r + 3 * rng.integers(0, n_e, N), -1)).astype(np.int64)
    e, Hp, Hl = rng.normal(size=(N, m)), rng.normal(size=(N, m, 6)), rng.normal(size=(N, m, 3))
    S, g_r, C, g_e = np.zeros((n_r, n_r)), np.zeros(n_r), np.zeros((n_e, 3, 3)), np.zeros((n_e, 3))
    w_e, w_rows, w_blk = np.empty(N, np.int64), np.empty((N, 6), np.int64), np.empty((N, 6, 3))
    cnt = accumulate_pose_point(S, g_r, C, g_e, off_p, off_l, e, Hp, Hl, n_r, w_e, w_rows, w_blk)
    n_all = n_r + 3 * n_e
    J = np.zeros((N * m, n_all))
    for n in range(N):
        if off_p[n] >= 0:
            J[n * m:(n + 1) * m, off_p[n]:off_p[n] + 6] = Hp[n]
        if off_l[n] >= 0:
            J[n * m:(n + 1) * m, off_l[n]:off_l[n] + 3] = Hl[n]
    H, g = J.T @ J, J.T @ e.ravel()
    np.testing.assert_allclose(S, H[:n_r, :n_r], atol=1e-12)
    np.testing.assert_allclose(g_r, g[:n_r], atol=1e-12)
    for le in range(n_e):
        sl = slice(n_r + 3 * le, n_r + 3 * le + 3)
        np.testing.assert_allclose(C[le], H[sl, sl], atol=1e-12)
        np.testing.assert_allclose(g_e[le], g[sl], atol=1e-12)
    coupled = (off_p >= 0) & (kind == 1)
    assert cnt == coupled.sum()
    W = np.zeros((n_r, 3 * n_e))
    for le, r, b in zip(w_e[:cnt], w_rows[:cnt], w_blk[:cnt]):
        W[r, 3 * le:3 * le + 3] += b
    np.testing.assert_allclose(W, H[:n_r, n_r:], atol=1e-12)


def test_accumulate_dense_skips_frozen_columns():
    rng = np.random.default_rng(7)
    N, m, D, n_r = 10, 3, 5, 8
    cols = np.stack([rng.permutation(n_r)[:D] for _ in range(N)]).astype(np.int64)   # distinct per factor
    cols[rng.random((N, D)) < 0.2] = -1                                                  # frozen
    J, e = rng.normal(size=(N, m, D)), rng.normal(size=(N, m))
    S, g = np.zeros((n_r, n_r)), np.zeros(n_r)
    accumulate_dense(S, g, cols, J, e)
    Jd = np.zeros((N * m, n_r))
    for n in range(N):
        for i, c in enumerate(cols[n]):
            if c >= 0:
                Jd[n * m:(n + 1) * m, c] += J[n, :, i]
    np.testing.assert_allclose(S, Jd.T @ Jd, atol=1e-12)
    np.testing.assert_allclose(g, Jd.T @ e.ravel(), atol=1e-12)


def test_whitening_equals_numpy_matmul():
    rng = np.random.default_rng(8)
    N, m = 30, 3
    W, e, H0, H1 = rng.normal(size=(N, m, m)), rng.normal(size=(N, m)), rng.normal(size=(N, m, 6)), rng.normal(size=(N, m, 3))
    e_w, G0, G1 = whiten_rows(W, e, H0, H1)
    np.testing.assert_allclose(e_w, (W @ e[:, :, None])[:, :, 0], rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(G0, W @ H0, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(G1, W @ H1, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(whiten_errors(W, e), e_w)
