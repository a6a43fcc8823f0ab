"""Batched measurement kernels: one numpy function per factor type, broadcast over N factors.

Every kernel has the signature ``kernel.evaluate(meas, cur, lin) -> (e, H)``:
``meas`` a dict of (N, ...) arrays, ``cur`` a tuple with one (N, ...) array per key
(poses as (N, 4, 4) matrices, points as (N, 3)), ``lin`` the same tuple at the
Jacobian point or ``None`` (then Jacobians are taken at ``cur``). It returns the
*unwhitened* error ``e = h(cur) - z`` of shape (N, m) and a list ``H`` with one
(N, m, d_k) Jacobian per key, evaluated at ``lin``. This is the FEJ semantics of
DESIGN.md in one call: residual at the current estimate, Jacobian at the mixed
point (first estimate where a key has one). ``evaluate(..., jacobians=False)``
returns ``(e, None)``.

Pose Jacobians are in GTSAM's Pose3 chart: right perturbation ``T Exp([w, v])``,
so for ``p_b = R^T (p_w - t)``: ``dp_b/dw = [p_b]x``, ``dp_b/dv = -I``,
``dp_b/dp_w = R^T`` (Dong-Si & Mourikis eq. 9, Chen et al. eq. 20-24 in this chart).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from custom_factors._camera_jit import camera_jacobians
from custom_factors._camera_jit import camera_points as _jit_camera_points
from custom_factors.lie import se3_adjoint, se3_inv, se3_log, se3_right_jacobian_inv, skew

POSE, POINT = "Pose3", "Point3"


def _point_in_frame(T_wb: np.ndarray, p_w: np.ndarray):
    """p_b = R_wb^T (p_w - t_wb) and its Jacobians wrt the pose tangent and p_w."""
    R = T_wb[:, :3, :3]
    Rt = np.swapaxes(R, 1, 2)
    p_b = (Rt @ (p_w - T_wb[:, :3, 3])[:, :, None])[:, :, 0]
    H_pose = np.concatenate([skew(p_b), np.broadcast_to(-np.eye(3), p_b.shape[:1] + (3, 3))], axis=2)
    return p_b, H_pose, Rt


def _camera_point_only(T_wb, p_w, T_bc):
    """``p_c`` of :func:`_to_camera` without the Jacobians (the same operations, so the same numbers)."""
    Rt = np.swapaxes(T_wb[:, :3, :3], 1, 2)
    p_b = (Rt @ (p_w - T_wb[:, :3, 3])[:, :, None])[:, :, 0]
    R_cb = T_bc[:3, :3].T
    return (p_b - T_bc[:3, 3]) @ R_cb.T


def _to_camera(T_wb, p_w, T_bc):
    """Point in the camera frame through the body-to-camera extrinsic T_bc (4x4)."""
    p_b, H_pose_b, Rt = _point_in_frame(T_wb, p_w)
    R_cb = T_bc[:3, :3].T
    p_c = (p_b - T_bc[:3, 3]) @ R_cb.T
    H_pose = R_cb @ H_pose_b
    H_point = R_cb @ Rt
    return p_c, H_pose, H_point


class _CameraKernel:
    """Shared by the camera kernels: points in the camera frame (cheirality checks use it)."""

    def camera_points(self, cur):
        """Points in the camera frame (N, 3) (compiled; the ``p_c`` of the Jacobian path)."""
        return _jit_camera_points(np.ascontiguousarray(cur[0], dtype=float), np.ascontiguousarray(cur[1], dtype=float),
                                  np.ascontiguousarray(self.T_body_cam, dtype=float))

    def point_jacobian(self, cur):
        """The point Jacobian of :meth:`evaluate` at ``cur`` (the same compiled computation)."""
        c = [np.ascontiguousarray(a, dtype=float) for a in (cur[0], cur[1])]
        return camera_jacobians(*c, *c, np.ascontiguousarray(self.T_body_cam, dtype=float), *self._jit_params())[2]

    def _compiled(self, meas, cur, lin):
        """Residual at ``cur`` and Jacobians at ``lin`` (``cur`` if None) by :func:`camera_jacobians`."""
        lin = cur if lin is None else lin
        c = [np.ascontiguousarray(a, dtype=float) for a in (cur[0], cur[1], lin[0], lin[1])]
        p_c, Hp, Hl = camera_jacobians(*c, np.ascontiguousarray(self.T_body_cam, dtype=float), *self._jit_params())
        return self.residual_from_camera(meas, p_c), [Hp, Hl]

    def _cur_and_lin(self, cur, lin, jacobians):
        """``p_c`` at ``cur``, and ``(p_c, H_pose, H_point)`` at the Jacobian point (``None`` without Jacobians)."""
        T_bc = np.asarray(self.T_body_cam)
        if jacobians and lin is None:
            full = _to_camera(cur[0], cur[1], T_bc)
            return full[0], full
        p_c = _camera_point_only(cur[0], cur[1], T_bc)
        return p_c, (_to_camera(lin[0], lin[1], T_bc) if jacobians else None)


@dataclass(frozen=True)
class MonoProjection(_CameraKernel):
    """Monocular bearing in normalized coordinates (Chen et al. eq. 14-16, App. C).

    ``p_c = R_bc^T (R_wb^T (p_w - t_wb) - t_bc)``, ``h = (x/z, y/z)``,
    ``e = h - z``; ``dh/dp_c = [[1/z, 0, -x/z^2], [0, 1/z, -y/z^2]]`` (eq. 24).
    Keys: (pose, point). ``T_body_cam`` is the body-to-camera extrinsic.
    """

    T_body_cam: np.ndarray = field(default_factory=lambda: np.eye(4))
    key_types: tuple = (POSE, POINT)
    key_dims: tuple = (6, 3)
    residual_dim: int = 2

    def residual_from_camera(self, meas, p_c):
        """``e = h(p_c) - z`` from points already in the camera frame (:meth:`camera_points`)."""
        return p_c[:, :2] / p_c[:, 2:3] - meas["z"]

    def _jit_params(self):
        return 0, 0.0, 0.0, 0.0

    def evaluate(self, meas, cur, lin=None, jacobians=True):
        if jacobians:
            return self._compiled(meas, cur, lin)
        return self.residual_from_camera(meas, self.camera_points(cur)), None

    def projection_jacobian(self, p_c):
        """``dh/dp_c`` (N, 2, 3)."""
        iz = 1.0 / p_c[:, 2]
        D = np.zeros((len(p_c), 2, 3))
        D[:, 0, 0] = D[:, 1, 1] = iz
        D[:, 0, 2] = -p_c[:, 0] * iz * iz
        D[:, 1, 2] = -p_c[:, 1] * iz * iz
        return D


@dataclass(frozen=True)
class StereoProjection(_CameraKernel):
    """Rectified stereo in pixels, GTSAM's ``StereoCamera`` model (Dong-Si & Mourikis eq. 43 in pixels).

    For ``p_c = (X, Y, Z)``: ``uL = fx X/Z + cx``, ``uR = fx (X - b)/Z + cx``,
    ``v = fy Y/Z + cy``; ``e = h(p_c) - z``. Keys: (pose, point).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    T_body_cam: np.ndarray = field(default_factory=lambda: np.eye(4))
    key_types: tuple = (POSE, POINT)
    key_dims: tuple = (6, 3)
    residual_dim: int = 3

    def residual_from_camera(self, meas, p_c):
        """``e = h(p_c) - z`` from points already in the camera frame (:meth:`camera_points`)."""
        X, Y, Z = p_c[:, 0], p_c[:, 1], p_c[:, 2]
        h = np.stack([self.fx * X / Z + self.cx, self.fx * (X - self.baseline) / Z + self.cx,
                      self.fy * Y / Z + self.cy], axis=1)
        return h - meas["z"]

    def _jit_params(self):
        return 1, float(self.fx), float(self.fy), float(self.baseline)

    def evaluate(self, meas, cur, lin=None, jacobians=True):
        if jacobians:
            return self._compiled(meas, cur, lin)
        return self.residual_from_camera(meas, self.camera_points(cur)), None

    def projection_jacobian(self, p_c):
        """``dh/dp_c`` (N, 3, 3)."""
        X, Y, Z = p_c[:, 0], p_c[:, 1], p_c[:, 2]
        iz = 1.0 / Z
        D = np.zeros((len(p_c), 3, 3))
        D[:, 0, 0] = D[:, 1, 0] = self.fx * iz
        D[:, 0, 2] = -self.fx * X * iz * iz
        D[:, 1, 2] = -self.fx * (X - self.baseline) * iz * iz
        D[:, 2, 1] = self.fy * iz
        D[:, 2, 2] = -self.fy * Y * iz * iz
        return D


@dataclass(frozen=True)
class PosePrior:
    """Prior on a pose: ``e = Log(T_prior^-1 T)``, ``de/dxi = J_r^-1(e)`` (as GTSAM 4.3's ``PriorFactorPose3``)."""

    key_types: tuple = (POSE,)
    key_dims: tuple = (6,)
    residual_dim: int = 6

    def evaluate(self, meas, cur, lin=None, jacobians=True):
        T_p_inv = se3_inv(meas["T"])
        e = se3_log(T_p_inv @ cur[0])
        if not jacobians:
            return e, None
        e_lin = e if lin is None else se3_log(T_p_inv @ lin[0])
        return e, [se3_right_jacobian_inv(e_lin)]


@dataclass(frozen=True)
class RelativePose:
    """Relative pose (GTSAM BetweenFactor): ``e = Log(T_ij^-1 T_i^-1 T_j)``.

    ``de/dxi_j = J_r^-1(e)``, ``de/dxi_i = -J_r^-1(e) Ad(T_j^-1 T_i)``.
    """

    key_types: tuple = (POSE, POSE)
    key_dims: tuple = (6, 6)
    residual_dim: int = 6

    def evaluate(self, meas, cur, lin=None, jacobians=True):
        M_inv = se3_inv(meas["T"])
        e = se3_log(M_inv @ se3_inv(cur[0]) @ cur[1])
        if not jacobians:
            return e, None
        Ti, Tj = cur if lin is None else lin
        e_lin = se3_log(M_inv @ se3_inv(Ti) @ Tj)
        Jr = se3_right_jacobian_inv(e_lin)
        return e, [-Jr @ se3_adjoint(se3_inv(Tj) @ Ti), Jr]


@dataclass(frozen=True)
class PoseDistance:
    """Distance between two pose positions (monocular scale): ``e = ||t_i - t_j|| - d``.

    With ``u = (t_i - t_j)/||t_i - t_j||``: ``de/dxi_i = [0, u^T R_i]``, ``de/dxi_j = [0, -u^T R_j]``.
    """

    key_types: tuple = (POSE, POSE)
    key_dims: tuple = (6, 6)
    residual_dim: int = 1

    def evaluate(self, meas, cur, lin=None, jacobians=True):
        d = cur[0][:, :3, 3] - cur[1][:, :3, 3]
        e = np.linalg.norm(d, axis=1, keepdims=True) - meas["d"].reshape(-1, 1)
        if not jacobians:
            return e, None
        Ti, Tj = cur if lin is None else lin
        dl = Ti[:, :3, 3] - Tj[:, :3, 3]
        u = dl / np.linalg.norm(dl, axis=1, keepdims=True)
        Hi = np.zeros((len(u), 1, 6))
        Hj = np.zeros((len(u), 1, 6))
        Hi[:, 0, 3:] = np.einsum("ni,nij->nj", u, Ti[:, :3, :3])
        Hj[:, 0, 3:] = -np.einsum("ni,nij->nj", u, Tj[:, :3, :3])
        return e, [Hi, Hj]
