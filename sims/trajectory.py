"""Continuous SE(3) trajectory: cumulative cubic B-spline on SO(3) beside a cubic B-spline in R^3.

Control poses ``(R_k, p_k)`` sit on uniform knots ``tau_k = t0 + k dt`` (default
``dt = 0.1 s``).  On segment ``i`` (``tau_i <= t < tau_{i+1}``, ``u = (t - tau_i)/dt``)
the spline uses control points ``i-1 .. i+2`` in cumulative form
(Kim et al. 1995; Sommer et al. 2020, "Efficient derivative computation for
cumulative B-splines on Lie groups")::

    R(t) = R_{i-1} Exp(B1(u) w_1) Exp(B2(u) w_2) Exp(B3(u) w_3),  w_j = Log(R_{i+j-2}^T R_{i+j-1})
    p(t) = p_{i-1} + sum_j B_j(u) (p_{i+j-1} - p_{i+j-2})

with the cumulative uniform cubic basis
``B1 = (5 + 3u - 3u^2 + u^3)/6, B2 = (1 + 3u + 3u^2 - 2u^3)/6, B3 = u^3/6``.
Both parts are C^2.  Derivatives are analytic: ``v = dp/dt``, ``a = d^2p/dt^2`` and the
body angular velocity (``R^T dR/dt = [w_body]x``) by the recursion
``w = A3^T (A2^T (B1' w_1) + B2' w_2) + B3' w_3`` with ``A_j = Exp(B_j w_j)``.

A B-spline approximates its control points: at a knot ``p(tau_i) = (p_{i-1} + 4 p_i + p_{i+1})/6``,
off by about ``dt^2 |a| / 6`` (1.7 mm at 1 m/s^2 for ``dt = 0.1 s``), rotations likewise.
The spline is defined on ``[start, end] = [tau_1, tau_{n-2}]``.
"""
from __future__ import annotations

import numpy as np

from custom_factors.lie import so3_exp, so3_log  # noqa: F401 (re-exported)
from fejgraph.errors import DataFormatError, TimestampError

DEFAULT_KNOT_DT = 0.1  # [s] uniform knot spacing


# ----------------------------------------------------------------------------- the spline
class SplineTrajectory:
    """Cumulative cubic B-spline on SO(3) x R^3 over uniform knots (see module docstring).

    ``R_ctrl (n,3,3)`` and ``p_ctrl (n,3)`` are the control poses (body to world) at
    ``t0 + k dt``; ``n >= 4``.  ``time_origin`` records the absolute time of spline
    time 0 when the input was rebased (bookkeeping only).  All queries take a float or an array of times in
    ``[start, end]`` and raise :class:`TimestampError` outside it.
    """

    def __init__(self, t0: float, dt: float, R_ctrl: np.ndarray, p_ctrl: np.ndarray, time_origin: float = 0.0):
        R_ctrl, p_ctrl = np.asarray(R_ctrl, float), np.asarray(p_ctrl, float)
        if dt <= 0 or R_ctrl.shape[0] < 4 or R_ctrl.shape[1:] != (3, 3) or p_ctrl.shape != (R_ctrl.shape[0], 3):
            raise ValueError(f"need dt > 0 and >= 4 control poses, got dt={dt}, R {R_ctrl.shape}, p {p_ctrl.shape}")
        self.t0, self.dt = float(t0), float(dt)
        self.time_origin = float(time_origin)  # absolute stamp of spline time 0 (see from_tum)
        self.R_ctrl, self.p_ctrl = R_ctrl, p_ctrl
        self._n = R_ctrl.shape[0]
        self._w = so3_log(np.swapaxes(R_ctrl[:-1], -1, -2) @ R_ctrl[1:])  # (n-1, 3)
        self._d = np.diff(p_ctrl, axis=0)  # (n-1, 3)

    # -- constructors
    @classmethod
    def from_poses(cls, t: np.ndarray, R_world_body: np.ndarray, p_world: np.ndarray,
                   knot_dt: float = DEFAULT_KNOT_DT, rebase: bool = False) -> "SplineTrajectory":
        """Resample timestamped poses to knots ``t[0] + k knot_dt`` (slerp / lerp), use them as control poses.

        ``rebase=True`` shifts time so that ``t[0]`` becomes 0 (kept in ``time_origin``).
        """
        t = np.asarray(t, float)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise TimestampError("pose timestamps must be a strictly increasing 1-D array of >= 2 values")
        origin = float(t[0]) if rebase else 0.0
        t = t - origin
        n = int(np.floor((t[-1] - t[0]) / knot_dt + 1e-9)) + 1
        if n < 4:
            raise TimestampError(f"poses span {t[-1] - t[0]:.3g} s, need >= {3 * knot_dt:.3g} s for a cubic spline")
        tau = t[0] + knot_dt * np.arange(n)
        j = np.clip(np.searchsorted(t, tau, side="right") - 1, 0, t.size - 2)
        s = np.clip((tau - t[j]) / (t[j + 1] - t[j]), 0.0, 1.0)
        R0, R1 = R_world_body[j], R_world_body[j + 1]
        R = R0 @ so3_exp(s[:, None] * so3_log(np.swapaxes(R0, -1, -2) @ R1))
        p = (1 - s)[:, None] * p_world[j] + s[:, None] * p_world[j + 1]
        return cls(t[0], knot_dt, R, p, time_origin=origin)

    @classmethod
    def from_tum(cls, path, knot_dt: float = DEFAULT_KNOT_DT, rebase: bool = True) -> "SplineTrajectory":
        """Spline through a TUM file (``timestamp tx ty tz qx qy qz qw ...``), resampled to ``knot_dt``.

        The file is read by :func:`fejgraph.io.read_tum`, with its checks (every line, and the
        physical plausibility of the motion: time unit, gaps, speed, acceleration). The quaternion
        is Hamilton body-to-world (OpenVINS's JPL ``q_GtoI`` has the same components). Rebased by
        default: spline time 0 is the file's first stamp (``time_origin``), because Unix stamps
        (~1.5e9 s) carry only ~2e-7 s of float64 resolution, too coarse for 400 Hz IMU steps.
        """
        from fejgraph.io.trajectory import read_tum

        traj = read_tum(path)
        if len(traj) < 2:
            raise DataFormatError(path, None, None, f"needs at least 2 poses, found {len(traj)}")
        return cls.from_poses(traj.stamps, traj.rotations(), traj.positions, knot_dt=knot_dt, rebase=rebase)

    @classmethod
    def builtin(cls, duration_s: float = 120.0, knot_dt: float = DEFAULT_KNOT_DT) -> "SplineTrajectory":
        """A figure-eight over ``[0, duration_s]``: mean speed 1.5 m/s (1.1-2.2 m/s), 40 s per loop.

        ``p = (10 sin(wt), 5 sin(2wt), 1.5 + 0.75 sin(0.2 t))`` m with ``w = 2 pi / 40``.
        Body axes as in OpenVINS's Gore file (and EuRoC's IMU, so that EuRoC's camera
        extrinsic looks ahead): z forward along the horizontal velocity heading ``psi``,
        y up, x left; then pitched down by ``15 + 5 sin(0.5 t)`` deg (about body x) and
        rolled by ``5 sin(0.37 t)`` deg (about body z):
        ``R = [left | up | fwd](psi) Rx(pitch) Rz(roll)``.
        """
        n = int(round(duration_s / knot_dt)) + 3
        t = knot_dt * (np.arange(n) - 1.0)
        w = 2 * np.pi / 40.0
        p = np.stack([10 * np.sin(w * t), 5 * np.sin(2 * w * t), 1.5 + 0.75 * np.sin(0.2 * t)], -1)
        psi = np.arctan2(10 * w * np.cos(2 * w * t), 10 * w * np.cos(w * t))
        c, s, z, o = np.cos(psi), np.sin(psi), np.zeros_like(psi), np.ones_like(psi)
        L = np.stack([np.stack([-s, z, c], -1), np.stack([c, z, s], -1), np.stack([z, o, z], -1)], -2)
        pitch = np.deg2rad(15 + 5 * np.sin(0.5 * t))
        roll = np.deg2rad(5 * np.sin(0.37 * t))
        ex, ez = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
        R = L @ so3_exp(pitch[:, None] * ex) @ so3_exp(roll[:, None] * ez)
        return cls(t[0], knot_dt, R, p)

    # -- range
    @property
    def start(self) -> float:
        return self.t0 + self.dt

    @property
    def end(self) -> float:
        return self.t0 + (self._n - 2) * self.dt

    # -- evaluation
    def _locate(self, t):
        t = np.asarray(t, float)
        tol = 1e-9 * max(1.0, abs(self.t0))
        if np.any(~np.isfinite(t)) or np.any(t < self.start - tol) or np.any(t > self.end + tol):
            lo, hi = np.nanmin(t), np.nanmax(t)
            raise TimestampError(f"time(s) [{lo!r}, {hi!r}] outside the spline's [{self.start!r}, {self.end!r}]")
        s = (t - self.t0) / self.dt
        i = np.clip(np.floor(s).astype(int), 1, self._n - 3)
        u = np.clip(s - i, 0.0, 1.0)
        return t.ndim == 0, np.atleast_1d(i), np.atleast_1d(u)

    @staticmethod
    def _basis(u, order):
        """Cumulative basis ``B1..B3`` (order 0) or its ``order``-th derivative in ``u``; shape (m, 3)."""
        if order == 0:
            return np.stack([(5 + 3 * u - 3 * u**2 + u**3) / 6, (1 + 3 * u + 3 * u**2 - 2 * u**3) / 6, u**3 / 6], -1)
        if order == 1:
            return np.stack([(3 - 6 * u + 3 * u**2) / 6, (3 + 6 * u - 6 * u**2) / 6, u**2 / 2], -1)
        return np.stack([u - 1, 1 - 2 * u, u], -1)

    def _rot_parts(self, i, u):
        B = self._basis(u, 0)
        w = np.stack([self._w[i - 1], self._w[i], self._w[i + 1]], 1)  # (m, 3, 3): j, xyz
        A = so3_exp(B[..., None] * w)  # (m, 3, 3, 3)
        return w, A

    def pose(self, t):
        """``(R_world_body (...,3,3), p_world (...,3))`` at ``t``."""
        scalar, i, u = self._locate(t)
        w, A = self._rot_parts(i, u)
        R = self.R_ctrl[i - 1] @ A[:, 0] @ A[:, 1] @ A[:, 2]
        B = self._basis(u, 0)
        p = self.p_ctrl[i - 1] + np.einsum("mj,mjk->mk", B, np.stack([self._d[i - 1], self._d[i], self._d[i + 1]], 1))
        return (R[0], p[0]) if scalar else (R, p)

    def _pos_deriv(self, t, order):
        scalar, i, u = self._locate(t)
        B = self._basis(u, order) / self.dt**order
        out = np.einsum("mj,mjk->mk", B, np.stack([self._d[i - 1], self._d[i], self._d[i + 1]], 1))
        return out[0] if scalar else out

    def velocity(self, t):
        """World-frame velocity ``dp/dt`` (...,3)."""
        return self._pos_deriv(t, 1)

    def acceleration(self, t):
        """World-frame acceleration ``d^2p/dt^2`` (...,3)."""
        return self._pos_deriv(t, 2)

    def angular_velocity_body(self, t):
        """Body angular velocity ``w`` with ``R^T dR/dt = [w]x`` (...,3) [rad/s]."""
        scalar, i, u = self._locate(t)
        w, A = self._rot_parts(i, u)
        Bd = self._basis(u, 1) / self.dt
        At = np.swapaxes(A, -1, -2)
        om = Bd[:, 0, None] * w[:, 0]
        om = np.einsum("mij,mj->mi", At[:, 1], om) + Bd[:, 1, None] * w[:, 1]
        om = np.einsum("mij,mj->mi", At[:, 2], om) + Bd[:, 2, None] * w[:, 2]
        return om[0] if scalar else om
