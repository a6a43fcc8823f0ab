"""Compiled camera-kernel Jacobians (numba): the operations of ``kernels._to_camera`` and the
projection Jacobians, as per-row loops (numpy's batched 3x3 products dominated the kernels).

Agrees with the numpy path to floating-point round-off (summation order of the small products).
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _camera_from_body(Tbc):  # pragma: no cover - compiled
    """``R_cb = R_bc^T`` (3, 3)."""
    Rcb = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Rcb[i, j] = Tbc[j, i]
    return Rcb


@njit(cache=True, inline="always")
def _to_camera(T, p, n, Rcb, Tbc, pb, out):  # pragma: no cover - compiled
    """Row ``n``: ``pb = R_wb^T (p_w - t_wb)`` and ``out = R_cb (pb - t_bc)`` (both written in place)."""
    for i in range(3):
        pb[i] = T[n, 0, i] * (p[n, 0] - T[n, 0, 3]) + T[n, 1, i] * (p[n, 1] - T[n, 1, 3]) \
            + T[n, 2, i] * (p[n, 2] - T[n, 2, 3])
    for i in range(3):
        out[i] = (pb[0] - Tbc[0, 3]) * Rcb[i, 0] + (pb[1] - Tbc[1, 3]) * Rcb[i, 1] + (pb[2] - Tbc[2, 3]) * Rcb[i, 2]


@njit(cache=True)
def camera_jacobians(Tc, pc, Tl, pl, Tbc, mode, fx, fy, baseline):  # pragma: no cover - compiled
    """``p_c`` at the current values (N, 3) and the whitening-free Jacobians at the linearization
    point: ``D R_cb [[p_b]x, -I]`` (N, m, 6) and ``D R_cb R_wb^T`` (N, m, 3), ``D = dh/dp_c``
    (mode 0: normalized mono, m = 2; mode 1: rectified stereo pixels, m = 3)."""
    N = Tc.shape[0]
    m = 2 if mode == 0 else 3
    p_cur = np.empty((N, 3))
    Hp = np.empty((N, m, 6))
    Hl = np.empty((N, m, 3))
    Rcb = _camera_from_body(Tbc)
    pb = np.empty(3)
    pcl = np.empty(3)
    HPc = np.empty((3, 6))
    HLc = np.empty((3, 3))
    D = np.zeros((3, 3))
    for n in range(N):
        _to_camera(Tc, pc, n, Rcb, Tbc, pb, p_cur[n])
        _to_camera(Tl, pl, n, Rcb, Tbc, pb, pcl)  # pb stays p_b at the linearization point
        # R_cb [[p_b]x, -I] and R_cb R_wb^T
        for i in range(3):
            r0, r1, r2 = Rcb[i, 0], Rcb[i, 1], Rcb[i, 2]
            HPc[i, 0] = r1 * pb[2] - r2 * pb[1]
            HPc[i, 1] = -r0 * pb[2] + r2 * pb[0]
            HPc[i, 2] = r0 * pb[1] - r1 * pb[0]
            HPc[i, 3] = -r0
            HPc[i, 4] = -r1
            HPc[i, 5] = -r2
            for j in range(3):
                HLc[i, j] = r0 * Tl[n, j, 0] + r1 * Tl[n, j, 1] + r2 * Tl[n, j, 2]
        X, Y, Z = pcl[0], pcl[1], pcl[2]
        iz = 1.0 / Z
        if mode == 0:
            D[0, 0] = iz
            D[0, 1] = 0.0
            D[0, 2] = -X * iz * iz
            D[1, 0] = 0.0
            D[1, 1] = iz
            D[1, 2] = -Y * iz * iz
        else:
            D[0, 0] = fx * iz
            D[0, 1] = 0.0
            D[0, 2] = -fx * X * iz * iz
            D[1, 0] = fx * iz
            D[1, 1] = 0.0
            D[1, 2] = -fx * (X - baseline) * iz * iz
            D[2, 0] = 0.0
            D[2, 1] = fy * iz
            D[2, 2] = -fy * Y * iz * iz
        for r in range(m):
            for j in range(6):
                Hp[n, r, j] = D[r, 0] * HPc[0, j] + D[r, 1] * HPc[1, j] + D[r, 2] * HPc[2, j]
            for j in range(3):
                Hl[n, r, j] = D[r, 0] * HLc[0, j] + D[r, 1] * HLc[1, j] + D[r, 2] * HLc[2, j]
    return p_cur, Hp, Hl


@njit(cache=True)
def camera_points(Tc, pc, Tbc):  # pragma: no cover - compiled
    """``p_c = R_cb (R_wb^T (p_w - t_wb) - t_bc)`` (N, 3): the ``p_c`` of :func:`camera_jacobians`."""
    N = Tc.shape[0]
    p_cur = np.empty((N, 3))
    Rcb = _camera_from_body(Tbc)
    pb = np.empty(3)
    for n in range(N):
        _to_camera(Tc, pc, n, Rcb, Tbc, pb, p_cur[n])
    return p_cur
