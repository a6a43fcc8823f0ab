"""Batched SO(3)/SE(3) maps in GTSAM's conventions (numpy, leading batch axis).

GTSAM's ``Pose3`` tangent is ``xi = [w, v]`` (rotation first) with a right
(body-frame) perturbation: ``T (+) xi = T Exp(xi)``, ``Exp(xi) = (Exp(w), J_l(w) v)``;
``localCoordinates(T1, T2) = Log(T1^-1 T2)``. Poses are (..., 4, 4) matrices.
"""
from __future__ import annotations

import numpy as np

_EPS = 1e-8


def skew(w: np.ndarray) -> np.ndarray:
    """[w]x for w of shape (..., 3) -> (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


def _theta_coeffs(theta: np.ndarray):
    """A = sin t / t, B = (1 - cos t)/t^2, C = (t - sin t)/t^3 with Taylor limits near 0."""
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    t2 = t * t
    A = np.where(small, 1 - theta**2 / 6, np.sin(t) / t)
    h = np.sin(t / 2) / (t / 2)                     # 1 - cos t = 2 sin^2(t/2): no cancellation
    B = np.where(small, 0.5 - theta**2 / 24, 0.5 * h * h)
    C = np.where(small, 1 / 6 - theta**2 / 120, (t - np.sin(t)) / (t2 * t))
    return A, B, C


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: Exp(w) = I + A [w]x + B [w]x^2."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)
    A, B, _ = _theta_coeffs(theta)
    W = skew(w)
    return np.eye(3) + A[..., None, None] * W + B[..., None, None] * (W @ W)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Log of rotation matrices (..., 3, 3) -> (..., 3): GTSAM's ``Rot3::Logmap`` (``|w| <= pi``).

    ``theta = arccos((tr R - 1)/2)``, ``w = theta / (2 sin theta) vee(R - R^T)`` (``1/2 + theta^2/12``
    near 0). Beyond ``cos theta < -0.99`` (3.0 rad), where ``sin theta`` from ``arccos`` loses
    precision, the axis comes from the symmetric part,
    ``n n^T = ((R + R^T)/2 - cos(theta) I) / (1 - cos(theta))``, its sign from ``vee(R - R^T)``,
    and ``theta = atan2(|vee|/2, cos theta)``.
    """
    R = np.asarray(R, dtype=float)
    tr = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    theta = np.arccos(tr)
    vee = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    small = theta < 1e-4
    near_pi = tr < -0.99
    s = np.where(small | near_pi, 1.0, np.sin(theta))
    factor = np.where(small, 0.5 + theta**2 / 12, theta / (2 * s))
    w = factor[..., None] * vee
    if np.any(near_pi):
        idx = np.nonzero(near_pi)
        Rp, c, v = R[idx], tr[idx], vee[idx]
        M = ((Rp + np.swapaxes(Rp, -1, -2)) / 2 - c[..., None, None] * np.eye(3)) / (1 - c)[..., None, None]
        j = np.argmax(np.diagonal(M, axis1=-2, axis2=-1), axis=-1)
        col = M[np.arange(len(j)), :, j]
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        sgn = np.sign(np.sum(axis * v, axis=-1))
        sgn = np.where(sgn == 0, 1.0, sgn)
        th = np.arctan2(0.5 * np.linalg.norm(v, axis=-1), c)
        w[idx] = axis * (th * sgn)[..., None]
    return w


def so3_left_jacobian(w: np.ndarray) -> np.ndarray:
    """J_l(w) = I + B [w]x + C [w]x^2."""
    theta = np.linalg.norm(w, axis=-1)
    _, B, C = _theta_coeffs(theta)
    W = skew(w)
    return np.eye(3) + B[..., None, None] * W + C[..., None, None] * (W @ W)


def so3_left_jacobian_inv(w: np.ndarray) -> np.ndarray:
    """J_l(w)^-1 = I - [w]x/2 + D [w]x^2, D = (1/t^2)(1 - A/(2B))."""
    theta = np.linalg.norm(w, axis=-1)
    A, B, _ = _theta_coeffs(theta)
    small = theta < 1e-4
    t2 = np.where(small, 1.0, theta**2)
    D = np.where(small, 1 / 12 + theta**2 / 720, (1 - A / (2 * B)) / t2)
    W = skew(w)
    return np.eye(3) - 0.5 * W + D[..., None, None] * (W @ W)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """GTSAM Pose3::Expmap for xi = [w, v] (..., 6) -> (..., 4, 4)."""
    xi = np.asarray(xi, dtype=float)
    w, v = xi[..., :3], xi[..., 3:]
    T = np.zeros(xi.shape[:-1] + (4, 4))
    T[..., :3, :3] = so3_exp(w)
    T[..., :3, 3] = np.einsum("...ij,...j->...i", so3_left_jacobian(w), v)
    T[..., 3, 3] = 1.0
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    """GTSAM Pose3::Logmap: (..., 4, 4) -> (..., 6) [w, v]."""
    T = np.asarray(T, dtype=float)
    w = so3_log(T[..., :3, :3])
    v = np.einsum("...ij,...j->...i", so3_left_jacobian_inv(w), T[..., :3, 3])
    return np.concatenate([w, v], axis=-1)


def se3_inv(T: np.ndarray) -> np.ndarray:
    R, t = T[..., :3, :3], T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def se3_adjoint(T: np.ndarray) -> np.ndarray:
    """Ad_T in GTSAM's [w, v] order: [[R, 0], [[t]x R, R]]."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    Ad = np.zeros(T.shape[:-2] + (6, 6))
    Ad[..., :3, :3] = R
    Ad[..., 3:, 3:] = R
    Ad[..., 3:, :3] = skew(t) @ R
    return Ad


def _se3_Q(w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Barfoot's Q(w, v), the off-diagonal block of the SE(3) left Jacobian (eq. 7.86)."""
    theta = np.linalg.norm(w, axis=-1)
    small = theta < 2e-2                            # series to t^4: truncation < 1e-16 there
    t = np.where(small, 1.0, theta)
    t2, t4 = theta**2, theta**4
    c1 = np.where(small, 1 / 6 - t2 / 120 + t4 / 5040, (t - np.sin(t)) / t**3)
    c2 = np.where(small, 1 / 24 - t2 / 720 + t4 / 40320, (t**2 + 2 * np.cos(t) - 2) / (2 * t**4))
    c3 = np.where(small, 1 / 120 - t2 / 2520 + t4 / 120960, (2 * t - 3 * np.sin(t) + t * np.cos(t)) / (2 * t**5))
    W, V = skew(w), skew(v)
    WV, VW = W @ V, V @ W
    WVW = WV @ W
    e = lambda c: c[..., None, None]  # noqa: E731
    return (0.5 * V + e(c1) * (WV + VW + WVW) + e(c2) * (W @ WV + VW @ W - 3 * WVW)
            + e(c3) * (WVW @ W + W @ WVW))


def se3_right_jacobian_inv(xi: np.ndarray) -> np.ndarray:
    """J_r(xi)^-1 = J_l(-xi)^-1 in [w, v] order: [[J^-1, 0], [-J^-1 Q J^-1, J^-1]] at -xi."""
    xi = -np.asarray(xi, dtype=float)
    w, v = xi[..., :3], xi[..., 3:]
    Ji = so3_left_jacobian_inv(w)
    Q = _se3_Q(w, v)
    out = np.zeros(xi.shape[:-1] + (6, 6))
    out[..., :3, :3] = Ji
    out[..., 3:, 3:] = Ji
    out[..., 3:, :3] = -Ji @ Q @ Ji
    return out
