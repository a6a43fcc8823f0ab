"""IMU factors on GTSAM's preintegration, native and with FEJ (Chen et al. 2023, Sec. 1.1).

One inertial state ("clone") ``i`` has three keys: pose ``X(i)`` (``Pose3``, ``T_world_body``),
velocity ``V(i)`` (3-vector, world frame) and bias ``B(i)`` (``imuBias.ConstantBias``,
``[acc, gyro]``). :class:`ImuKeys` names them. Between two clones the IMU constraint is
GTSAM's ``CombinedImuFactor(X(i), V(i), X(j), V(j), B(i), B(j), pim)``: the preintegrated
rotation, velocity and position increments (Forster et al.; Chen et al. eq. 5-12) with the
first-order bias correction, plus the bias random walk ``B(j) - B(i)`` (15 rows, order
``[rot, pos, vel, bias_acc, bias_gyro]``).

FEJ (DESIGN.md, "FEJ semantics"): the residual at the current values, the Jacobian at the
mixed point (first estimate of each key that has one). Poses and velocities get first
estimates, biases never do (Chen et al. Alg. 1). Two ways to get it:

- in :class:`fejgraph.engine.Smoother` (or ``fejgraph.FixedLagSmoother``), add the *native*
  factor: the smoother itself evaluates its Jacobian at the mixed point;
- in a plain GTSAM graph, :func:`combined_imu_factor_fej` wraps it with
  :func:`custom_factors.wrap.fej_wrap` (a ``CustomFactor`` reading a first-estimate store).

This module depends on gtsam and numpy only (no ``fejgraph``, no ``sims``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from custom_factors.wrap import fej_wrap

__all__ = [
    "ImuKeys",
    "integrate",
    "combined_imu_factor",
    "combined_imu_factor_fej",
    "predict",
    "initial_prior_factors",
]


@dataclass(frozen=True)
class ImuKeys:
    """The keys of one inertial state: pose, velocity, bias."""

    pose: int
    vel: int
    bias: int

    @classmethod
    def at(cls, i: int) -> "ImuKeys":
        """``X(i), V(i), B(i)`` from ``gtsam.symbol_shorthand``."""
        return cls(X(i), V(i), B(i))

    def __iter__(self):
        return iter((self.pose, self.vel, self.bias))


def integrate(params: gtsam.PreintegrationCombinedParams, bias: gtsam.imuBias.ConstantBias,
              acc: np.ndarray, gyro: np.ndarray, dt: np.ndarray) -> gtsam.PreintegratedCombinedMeasurements:
    """Preintegrate readings ``(acc_k, gyro_k, dt_k)`` (body frame) at the bias estimate ``bias``."""
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    acc, gyro = np.asarray(acc, float).reshape(-1, 3), np.asarray(gyro, float).reshape(-1, 3)
    dt = np.broadcast_to(np.asarray(dt, float), (len(acc),))
    for a, w, d in zip(acc, gyro, dt):
        pim.integrateMeasurement(a, w, float(d))
    return pim


def combined_imu_factor(pim: gtsam.PreintegratedCombinedMeasurements, keys_i: ImuKeys,
                        keys_j: ImuKeys) -> gtsam.CombinedImuFactor:
    """Native ``CombinedImuFactor(X(i), V(i), X(j), V(j), B(i), B(j), pim)``."""
    return gtsam.CombinedImuFactor(keys_i.pose, keys_i.vel, keys_j.pose, keys_j.vel, keys_i.bias, keys_j.bias, pim)


def combined_imu_factor_fej(pim: gtsam.PreintegratedCombinedMeasurements, keys_i: ImuKeys, keys_j: ImuKeys,
                            first_estimates) -> gtsam.CustomFactor:
    """The same factor with FEJ for a GTSAM graph (:func:`custom_factors.wrap.fej_wrap`).

    ``first_estimates``: any ``.get(key) -> value | None`` store (e.g. ``fejgraph.FirstEstimates``);
    record first estimates for pose and velocity keys only, never for biases.
    """
    return fej_wrap(combined_imu_factor(pim, keys_i, keys_j), first_estimates)


def predict(pim: gtsam.PreintegratedCombinedMeasurements, pose: gtsam.Pose3, vel,
            bias: gtsam.imuBias.ConstantBias) -> tuple[gtsam.Pose3, np.ndarray]:
    """Propagate ``(pose, vel)`` through ``pim`` at ``bias`` (GTSAM's ``predict``): the next clone's guess."""
    nav = pim.predict(gtsam.NavState(pose, np.asarray(vel, float)), bias)
    return nav.pose(), np.asarray(nav.velocity(), float)


def initial_prior_factors(keys: ImuKeys, pose: gtsam.Pose3, vel, bias: gtsam.imuBias.ConstantBias,
                          pose_sigmas: Iterable[float], vel_sigma: float,
                          bias_sigmas: Iterable[float]) -> list[gtsam.NoiseModelFactor]:
    """Priors that start an estimator: ``PriorFactorPose3`` (sigmas ``[rot x3, trans x3]``, GTSAM's
    chart: ``e = Log(T_prior^-1 T)``), ``PriorFactorVector`` on the velocity (isotropic) and
    ``PriorFactorConstantBias`` (sigmas ``[acc x3, gyro x3]``)."""
    return [
        gtsam.PriorFactorPose3(keys.pose, pose, gtsam.noiseModel.Diagonal.Sigmas(np.asarray(list(pose_sigmas), float))),
        gtsam.PriorFactorVector(keys.vel, np.asarray(vel, float), gtsam.noiseModel.Isotropic.Sigma(3, float(vel_sigma))),
        gtsam.PriorFactorConstantBias(keys.bias, bias,
                                      gtsam.noiseModel.Diagonal.Sigmas(np.asarray(list(bias_sigmas), float))),
    ]
