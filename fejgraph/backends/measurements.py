"""The measurement records every estimator back end takes: the simulations and the real-data runs feed these.

Every variant (our FEJ/STANDARD/FIXED smoother, GTSAM's fixed-lag smoothers, the
BATCH reference) receives exactly these records and turns them into its own
factors (:mod:`fejgraph.backends.factors`), so all variants see the same measurements.

Measurement models (the same in every back end):
- ``StereoObs``: GTSAM's rectified stereo model (``gtsam.StereoCamera``):
  ``z = (uL, uR, v)`` in pixels, ``uL = fx X/Z + cx``, ``uR = fx (X - b)/Z + cx``,
  ``v = fy Y/Z + cy`` for the point ``(X, Y, Z)`` in the left camera frame;
  isotropic pixel noise ``sigma_px`` on each component.
- ``MonoObs``: normalized image coordinates ``z = (X/Z, Y/Z)`` of the point in the
  camera frame (Chen et al. eq. 14-16), noise ``sigma_px / f`` on each component.
- ``PosePrior``: prior on a Pose3 in GTSAM's chart, ``e = Log(T_prior^-1 T)``,
  sigmas ordered ``[rot(3), trans(3)]``.
- ``DistanceObs``: ``e = ||t_1 - t_2|| - d`` between the positions of two poses
  (the scale constraint of monocular VO).

VINS adds the IMU and the priors of a clone (its keys :class:`custom_factors.imu.ImuKeys`), each record
with its native GTSAM factors (``factors()``):

- ``ImuObs``: preintegrated readings between two clones, a ``CombinedImuFactor``;
- ``StatePrior``: the initial priors on one clone's pose, velocity and bias;
- ``VelocityPrior``: a prior on one clone's velocity (e.g. a zero-velocity update at rest).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import gtsam
import numpy as np

from custom_factors.imu import ImuKeys, combined_imu_factor, initial_prior_factors

__all__ = ["StereoObs", "MonoObs", "PosePrior", "DistanceObs", "Measurement", "CameraModel", "ImuObs", "StatePrior",
           "VelocityPrior"]


@dataclass(frozen=True)
class StereoObs:
    pose_key: int
    landmark_key: int
    z: np.ndarray  # (3,) uL, uR, v [px]


@dataclass(frozen=True)
class MonoObs:
    pose_key: int
    landmark_key: int
    z: np.ndarray  # (2,) normalized x/z, y/z


@dataclass(frozen=True)
class PosePrior:
    key: int
    pose: gtsam.Pose3
    sigmas: np.ndarray  # (6,) [rot, trans]


@dataclass(frozen=True)
class DistanceObs:
    key1: int
    key2: int
    distance: float
    sigma: float


Measurement = Union[StereoObs, MonoObs, PosePrior, DistanceObs]


@dataclass(frozen=True)
class CameraModel:
    """Pinhole (and stereo) intrinsics shared by the simulator and the back ends."""

    fx: float = 500.0
    fy: float = 500.0
    cx: float = 207.1
    cy: float = 207.1
    baseline: float = 0.12  # [m], stereo only
    sigma_px: float = 1.0

    def stereo_calibration(self) -> gtsam.Cal3_S2Stereo:
        return gtsam.Cal3_S2Stereo(self.fx, self.fy, 0.0, self.cx, self.cy, self.baseline)


@dataclass(frozen=True)
class ImuObs:
    """Preintegrated IMU readings between two clones (a ``CombinedImuFactor``)."""

    keys_i: ImuKeys
    keys_j: ImuKeys
    pim: gtsam.PreintegratedCombinedMeasurements

    def factors(self) -> list:
        return [combined_imu_factor(self.pim, self.keys_i, self.keys_j)]


@dataclass(frozen=True)
class StatePrior:
    """The initial priors on pose, velocity and bias of one clone."""

    keys: ImuKeys
    pose: gtsam.Pose3
    vel: np.ndarray
    bias: gtsam.imuBias.ConstantBias
    pose_sigmas: np.ndarray   # [rot x3, trans x3]
    vel_sigma: float
    bias_sigmas: np.ndarray   # [acc x3, gyro x3]

    def factors(self) -> list:
        return initial_prior_factors(self.keys, self.pose, self.vel, self.bias, self.pose_sigmas,
                                     self.vel_sigma, self.bias_sigmas)


@dataclass(frozen=True)
class VelocityPrior:
    """A prior ``v = vel`` on one clone's velocity (isotropic ``sigma``), e.g. a zero-velocity update at rest."""

    key: int
    vel: np.ndarray
    sigma: float

    def factors(self) -> list:
        return [gtsam.PriorFactorVector(self.key, np.asarray(self.vel, float),
                                        gtsam.noiseModel.Isotropic.Sigma(3, float(self.sigma)))]
