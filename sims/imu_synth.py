"""IMU readings synthesized from exact increments of a :class:`~sims.trajectory.SplineTrajectory`.

Reading ``k`` holds over ``[t_k, t_k + dt_k)`` (``t_{k+1} = t_k + dt_k``), in the body frame.
With the true states ``(R_k, p_k, v_k)`` of the spline at the boundaries::

    gyro_k = Log(R_k^T R_{k+1}) / dt_k                       + b_g,k + n_g,k
    acc_k  = R_k^T ((v_{k+1} - v_k) / dt_k - g_world)         + b_a,k + n_a,k,   g_world = (0, 0, -g)

This matches GTSAM's discrete preintegration (``PreintegratedCombinedMeasurements``,
``MakeSharedU(g)``): one step is ``dR = Exp(w dt)``, ``dv = R_k a dt``,
``dp = v dt + R_k a dt^2/2`` with the rotation at the start of the step.  So for
noiseless readings, preintegration reproduces the rotation (exactly for a manifold
integrator; GTSAM 4.3's pip wheel integrates the rotation in the tangent space to first
order, measured <= 1e-7 rad over 0.1 s on the Gore file against 5e-5 rad of gyro noise)
and the velocity (exactly but for that rotation error, <= 3e-8 m/s on Gore against
6e-4 m/s of accelerometer noise over 0.1 s).  The position follows the trapezoidal
rule ``dp = dt (v_k + v_{k+1})/2``; by Euler-Maclaurin its error over ``[t_i, t_j]`` is
``dt^2/12 (a(t_j) - a(t_i)) + O(dt^4)``: it telescopes instead of growing with the
interval, about 5e-7 m per m/s^2 of acceleration change at 400 Hz (<= 3e-6 m on Gore),
against about 4e-5 m of accelerometer position noise over 0.1 s.
(Sampling ``a(t)`` and ``w(t)`` at midpoints instead leaves a velocity error
``~ w x a dt T/2`` as large as the accelerometer noise.)

The readings are not the continuous specific force sampled at ``t_k``: they are the
piecewise-constant inputs under which GTSAM's integrator is exact.

Noise (continuous-time densities, OpenVINS defaults): white ``sigma_d = sigma / sqrt(dt)``
per reading; biases are random walks ``b_{k+1} = b_k + sigma_walk sqrt(dt) N(0, I)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from fejgraph.errors import TimestampError
from sims.trajectory import SplineTrajectory, so3_log


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise densities (OpenVINS defaults)."""

    gyro_noise: float = 1.6968e-4  # [rad/s/sqrt(Hz)] gyroscope white noise
    gyro_bias_walk: float = 1.9393e-5  # [rad/s^2/sqrt(Hz)] gyroscope bias random walk
    acc_noise: float = 2.0e-3  # [m/s^2/sqrt(Hz)] accelerometer white noise
    acc_bias_walk: float = 3.0e-3  # [m/s^3/sqrt(Hz)] accelerometer bias random walk

    def preintegration_params(self, gravity: float = 9.81,
                              integration_sigma: float = 1e-8) -> gtsam.PreintegrationCombinedParams:
        """``MakeSharedU(gravity)`` with these densities (squared) as covariances.

        ``integration_sigma`` [m/s/sqrt(Hz)] is GTSAM's integration-uncertainty term; the
        synthesized readings have no integration error worth modelling, so keep it tiny.
        """
        p = gtsam.PreintegrationCombinedParams.MakeSharedU(gravity)
        I3 = np.eye(3)
        p.setGyroscopeCovariance(self.gyro_noise**2 * I3)
        p.setAccelerometerCovariance(self.acc_noise**2 * I3)
        p.setBiasOmegaCovariance(self.gyro_bias_walk**2 * I3)
        p.setBiasAccCovariance(self.acc_bias_walk**2 * I3)
        p.setIntegrationCovariance(integration_sigma**2 * I3)
        return p


@dataclass(frozen=True)
class ImuData:
    """IMU stream: reading ``k`` holds on ``[t[k], t[k] + dt[k])``; biases are the true ones over it.

    ``bias_gyro[k]``/``bias_acc[k]`` is the true bias at ``t[k]`` (constant over the step).
    """

    t: np.ndarray  # (n,) [s] start of each interval
    dt: np.ndarray  # (n,) [s]
    gyro: np.ndarray  # (n, 3) [rad/s] body frame
    acc: np.ndarray  # (n, 3) [m/s^2] body frame, specific force R^T (a - g_world)
    bias_gyro: np.ndarray  # (n, 3) true gyroscope bias
    bias_acc: np.ndarray  # (n, 3) true accelerometer bias

    def __len__(self) -> int:
        return int(self.t.size)

    def integrate(self, pim: gtsam.PreintegratedCombinedMeasurements, lo: int = 0, hi: int | None = None):
        """Feed readings ``lo .. hi-1`` into ``pim`` (``integrateMeasurement(acc, gyro, dt)``); returns it."""
        for k in range(lo, len(self) if hi is None else hi):
            pim.integrateMeasurement(self.acc[k], self.gyro[k], float(self.dt[k]))
        return pim


def imu_times(t_start: float, n_steps: int, rate_hz: float) -> np.ndarray:
    """Boundaries ``t_start + k / rate_hz``, ``k = 0..n_steps`` (computed by multiplication, no drift)."""
    return t_start + np.arange(n_steps + 1) / float(rate_hz)


def _check_times(times: np.ndarray) -> np.ndarray:
    times = np.asarray(times, float)
    if times.ndim != 1 or times.size < 2:
        raise TimestampError(f"need a 1-D array of >= 2 IMU boundary times, got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        raise TimestampError(f"IMU time {int(np.flatnonzero(~np.isfinite(times))[0])} is not finite")
    dt = np.diff(times)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0])
        raise TimestampError(f"IMU times not increasing at index {k + 1}: {times[k + 1]!r} after {times[k]!r}")
    med = float(np.median(dt))
    gaps = np.flatnonzero(dt > 1.5 * med)
    if gaps.size:
        k = int(gaps[0])
        raise TimestampError(f"IMU gap of {dt[k]:.6g} s after t={times[k]!r} (nominal step {med:.6g} s)")
    return times


def synthesize_imu(trajectory: SplineTrajectory, times: np.ndarray, *, gravity: float = 9.81,
                   noise: ImuNoise | None = None, rng: np.random.Generator | None = None,
                   bias_gyro0=(0.0, 0.0, 0.0), bias_acc0=(0.0, 0.0, 0.0)) -> ImuData:
    """Readings over the intervals between consecutive ``times`` (n+1 boundaries -> n readings).

    ``noise=None`` gives noiseless readings with constant biases ``bias_*0``; otherwise
    white noise and bias random walks are drawn from ``rng`` (required) in the fixed
    order gyro white, acc white, gyro walk, acc walk.  Raises :class:`TimestampError` on
    non-increasing times, gaps (a step over 1.5 x the median) or times outside the spline.
    """
    times = _check_times(times)
    R, _ = trajectory.pose(times)
    v = trajectory.velocity(times)
    dt = np.diff(times)
    g_world = np.array([0.0, 0.0, -gravity])
    Rt = np.swapaxes(R[:-1], -1, -2)
    gyro = so3_log(Rt @ R[1:]) / dt[:, None]
    acc = np.einsum("nij,nj->ni", Rt, (v[1:] - v[:-1]) / dt[:, None] - g_world)
    n = dt.size
    bg = np.broadcast_to(np.asarray(bias_gyro0, float), (n, 3)).copy()
    ba = np.broadcast_to(np.asarray(bias_acc0, float), (n, 3)).copy()
    if noise is not None:
        if rng is None:
            raise ValueError("synthesize_imu: a seeded numpy Generator `rng` is required when noise is set")
        sq = np.sqrt(dt)[:, None]
        white_g = rng.standard_normal((n, 3)) * noise.gyro_noise / sq
        white_a = rng.standard_normal((n, 3)) * noise.acc_noise / sq
        walk_g = rng.standard_normal((n, 3)) * noise.gyro_bias_walk * sq
        walk_a = rng.standard_normal((n, 3)) * noise.acc_bias_walk * sq
        bg[1:] += np.cumsum(walk_g[:-1], axis=0)
        ba[1:] += np.cumsum(walk_a[:-1], axis=0)
        gyro = gyro + bg + white_g
        acc = acc + ba + white_a
    else:
        gyro, acc = gyro + bg, acc + ba
    return ImuData(t=times[:-1].copy(), dt=dt, gyro=gyro, acc=acc, bias_gyro=bg, bias_acc=ba)
