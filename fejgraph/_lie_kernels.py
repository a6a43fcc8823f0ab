"""Compiled SE(3) exp/log for the smoother's small per-iteration batches (numba).

The same formulas as :mod:`custom_factors.lie` (GTSAM's Pose3 chart ``[w, v]``, the same
small-angle series and thresholds), written as loops: on the few poses of an LM candidate or
a marginal prior, numpy's per-call overhead dominated. Results agree with the numpy versions
to floating-point round-off (summation order of the 3x3 products). Rotations beyond 3.0 rad
(``cos theta < -0.99``) are left to the numpy ``se3_log`` (its axis-from-symmetric-part branch).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from custom_factors.lie import se3_log as _se3_log_np


@njit(cache=True)
def _coeffs(theta):  # pragma: no cover - compiled
    if theta < 1e-4:
        th2 = theta * theta
        return 1 - th2 / 6, 0.5 - th2 / 24, 1 / 6 - th2 / 120
    h = math.sin(theta / 2) / (theta / 2)
    return math.sin(theta) / theta, 0.5 * h * h, (theta - math.sin(theta)) / (theta * theta * theta)


@njit(cache=True)
def _skew_sq(w, W, W2):  # pragma: no cover - compiled
    W[0, 0], W[0, 1], W[0, 2] = 0.0, -w[2], w[1]
    W[1, 0], W[1, 1], W[1, 2] = w[2], 0.0, -w[0]
    W[2, 0], W[2, 1], W[2, 2] = -w[1], w[0], 0.0
    for i in range(3):
        for j in range(3):
            W2[i, j] = W[i, 0] * W[0, j] + W[i, 1] * W[1, j] + W[i, 2] * W[2, j]


@njit(cache=True)
def se3_exp_batch(xi):  # pragma: no cover - compiled
    """(N, 6) ``[w, v]`` -> (N, 4, 4) ``Exp``."""
    N = xi.shape[0]
    T = np.zeros((N, 4, 4))
    W = np.empty((3, 3))
    W2 = np.empty((3, 3))
    w = np.empty(3)
    for n in range(N):
        for i in range(3):
            w[i] = xi[n, i]
        theta = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        A, B, C = _coeffs(theta)
        _skew_sq(w, W, W2)
        for i in range(3):
            acc = 0.0
            for j in range(3):
                eye = 1.0 if i == j else 0.0
                T[n, i, j] = eye + A * W[i, j] + B * W2[i, j]
                acc += (eye + B * W[i, j] + C * W2[i, j]) * xi[n, 3 + j]
            T[n, i, 3] = acc
        T[n, 3, 3] = 1.0
    return T


@njit(cache=True)
def _se3_log_batch(T):  # pragma: no cover - compiled
    """(N, 4, 4) -> ((N, 6) ``Log``, any rotation near pi)."""
    N = T.shape[0]
    out = np.empty((N, 6))
    W = np.empty((3, 3))
    W2 = np.empty((3, 3))
    w = np.empty(3)
    near_pi = False
    for n in range(N):
        tr = ((T[n, 0, 0] + T[n, 1, 1] + T[n, 2, 2]) - 1) / 2
        tr = min(max(tr, -1.0), 1.0)
        if tr < -0.99:
            near_pi = True
            continue
        theta = math.acos(tr)
        if theta < 1e-4:
            factor = 0.5 + theta * theta / 12
        else:
            factor = theta / (2 * math.sin(theta))
        w[0] = factor * (T[n, 2, 1] - T[n, 1, 2])
        w[1] = factor * (T[n, 0, 2] - T[n, 2, 0])
        w[2] = factor * (T[n, 1, 0] - T[n, 0, 1])
        th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        A, B, _ = _coeffs(th)
        if th < 1e-4:
            D = 1 / 12 + th * th / 720
        else:
            D = (1 - A / (2 * B)) / (th * th)
        _skew_sq(w, W, W2)
        for i in range(3):
            out[n, i] = w[i]
            acc = 0.0
            for j in range(3):
                eye = 1.0 if i == j else 0.0
                acc += (eye - 0.5 * W[i, j] + D * W2[i, j]) * T[n, j, 3]
            out[n, 3 + i] = acc
    return out, near_pi


def se3_log_batch(T: np.ndarray) -> np.ndarray:
    """(N, 4, 4) -> (N, 6) ``Log``; the numpy version if a rotation is beyond 3.0 rad."""
    out, near_pi = _se3_log_batch(np.ascontiguousarray(T, dtype=float))
    return _se3_log_np(T) if near_pi else out
