"""Measurement records (:mod:`fejgraph.backends.measurements`) -> native GTSAM factors, the factors of every
back end (ours and GTSAM's smoothers alike):

- ``StereoObs`` -> ``GenericStereoFactor3D(StereoPoint2(uL, uR, v), Isotropic(3, sigma_px), X, L, Cal3_S2Stereo)``;
- ``MonoObs`` -> ``GenericProjectionFactorCal3_S2(Point2(z), Isotropic(2, sigma_px / fx), X, L, Cal3_S2(1, 1, 0, 0, 0))``
  (normalized coordinates: unit intrinsics);
- ``PosePrior`` -> ``PriorFactorPose3(key, pose, Diagonal.Sigmas([rot, trans]))``;
- ``DistanceObs`` -> ``RangeFactorPose3(key1, key2, d, Isotropic(1, sigma))``.

VINS (:class:`VinsFactorBuilder`): ``MonoObs`` through the camera-IMU extrinsic
(:mod:`fejgraph.backends.gtsam_vins`), the IMU and prior records by their own ``factors()``.
"""
from __future__ import annotations

import gtsam
import numpy as np

from custom_factors.imu import ImuKeys
from fejgraph.backends.measurements import (CameraModel, DistanceObs, ImuObs, Measurement, MonoObs, PosePrior,
                                             StatePrior, StereoObs, VelocityPrior)

__all__ = ["GtsamFactorBuilder", "VinsFactorBuilder", "native_factors", "measurement_keys", "observed_landmarks",
           "new_values", "new_vins_values"]


class GtsamFactorBuilder:
    """Measurement records -> native GTSAM factors (noise models built once)."""

    def __init__(self, camera_model: CameraModel):
        cm = camera_model
        self.camera_model = cm
        self.K_stereo = cm.stereo_calibration()
        self.K_unit = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)
        self.noise_stereo = gtsam.noiseModel.Isotropic.Sigma(3, cm.sigma_px)
        self.noise_mono = gtsam.noiseModel.Isotropic.Sigma(2, cm.sigma_px / cm.fx)

    def factor(self, m: Measurement):
        if isinstance(m, StereoObs):
            uL, uR, v = (float(c) for c in m.z)
            return gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(uL, uR, v), self.noise_stereo,
                                               m.pose_key, m.landmark_key, self.K_stereo)
        if isinstance(m, MonoObs):
            return gtsam.GenericProjectionFactorCal3_S2(gtsam.Point2(*np.asarray(m.z, float)), self.noise_mono,
                                                        m.pose_key, m.landmark_key, self.K_unit)
        if isinstance(m, PosePrior):
            return gtsam.PriorFactorPose3(m.key, m.pose,
                                          gtsam.noiseModel.Diagonal.Sigmas(np.asarray(m.sigmas, float)))
        if isinstance(m, DistanceObs):
            return gtsam.RangeFactorPose3(m.key1, m.key2, float(m.distance),
                                          gtsam.noiseModel.Isotropic.Sigma(1, float(m.sigma)))
        raise TypeError(f"unknown measurement type {type(m).__name__}")

    def graph(self, measurements) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for m in measurements:
            g.add(self.factor(m))
        return g


def measurement_keys(m: Measurement) -> tuple[int, ...]:
    """The keys a measurement record touches."""
    if isinstance(m, (StereoObs, MonoObs)):
        return (m.pose_key, m.landmark_key)
    if isinstance(m, PosePrior):
        return (m.key,)
    return (m.key1, m.key2)


def observed_landmarks(measurements) -> set[int]:
    """The landmarks the vision records among ``measurements`` observe."""
    return {m.landmark_key for m in measurements if isinstance(m, (StereoObs, MonoObs))}


def new_values(pose_key, pose_guess, new_landmarks) -> gtsam.Values:
    """One frame's new pose and landmarks (``{key: world point}``) as ``gtsam.Values``."""
    v = gtsam.Values()
    v.insert(pose_key, pose_guess)
    for lk, p in new_landmarks.items():
        v.insert(lk, gtsam.Point3(*np.asarray(p, float)))
    return v


def native_factors(m) -> list:
    """The GTSAM factors of an IMU or prior record (:class:`ImuObs`, :class:`StatePrior`,
    :class:`VelocityPrior`); ``TypeError`` for any other record."""
    if isinstance(m, (ImuObs, StatePrior, VelocityPrior)):
        return m.factors()
    raise TypeError(f"unknown measurement {type(m).__name__}")


class VinsFactorBuilder:
    """VINS measurement records -> native GTSAM factors (noise models built once); ``camera``: a
    :class:`fejgraph.backends.vins.VinsCamera`."""

    def __init__(self, camera):
        self.K_unit = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)
        self.body_P_cam = gtsam.Pose3(np.asarray(camera.T_body_cam, float))
        self.noise_mono = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(camera.sigma_norm, float))

    def graph(self, measurements) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for m in measurements:
            if isinstance(m, MonoObs):
                g.add(gtsam.GenericProjectionFactorCal3_S2(np.asarray(m.z, float), self.noise_mono, m.pose_key,
                                                           m.landmark_key, self.K_unit, self.body_P_cam))
            else:
                for f in native_factors(m):
                    g.add(f)
        return g


def new_vins_values(keys: ImuKeys, guess, new_landmarks: dict) -> gtsam.Values:
    """One frame's new clone (``guess``: pose, velocity, bias) and landmarks as ``gtsam.Values``."""
    pose, vel, bias = guess
    v = gtsam.Values()
    v.insert(keys.pose, pose)
    v.insert(keys.vel, np.asarray(vel, float))
    v.insert(keys.bias, bias)
    for lk, p in new_landmarks.items():
        v.insert(lk, np.asarray(p, float))
    return v
