"""Measurement records (:mod:`fejgraph.backends.measurements`) -> native GTSAM factors, the factors of every
back end (ours and GTSAM's smoothers alike):

- ``StereoObs`` -> ``GenericStereoFactor3D(StereoPoint2(uL, uR, v), Isotropic(3, sigma_px), X, L, Cal3_S2Stereo)``;
- ``MonoObs`` -> ``GenericProjectionFactorCal3_S2(Point2(z), Isotropic(2, sigma_px / fx), X, L, Cal3_S2(1, 1, 0, 0, 0))``
  (normalized coordinates: unit intrinsics);
- ``PosePrior`` -> ``PriorFactorPose3(key, pose, Diagonal.Sigmas([rot, trans]))``;
- ``DistanceObs`` -> ``RangeFactorPose3(key1, key2, d, Isotropic(1, sigma))``.
"""
from __future__ import annotations

import gtsam
import numpy as np

from fejgraph.backends.measurements import CameraModel, DistanceObs, Measurement, MonoObs, PosePrior, StereoObs

__all__ = ["GtsamFactorBuilder", "measurement_keys", "observed_landmarks", "new_values"]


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
