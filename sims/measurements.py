"""A neutral vocabulary of simulated measurements, shared by every estimator back end.

Every variant (our FEJ/STANDARD/FIXED smoother, GTSAM's fixed-lag smoothers, the
BATCH reference) receives exactly these records and turns them into its own
factors, so all variants see the same measurements.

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
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Union

import gtsam
import numpy as np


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
class FrameObservations:
    """What one simulated frame observes; row ``i`` is feature ``feature_ids[i]``.

    ``z``: the noisy measurement (mono: normalized ``(X/Z, Y/Z)``, ``(m, 2)``; stereo: ``(uL, uR, v)``
    px, ``(m, 3)``); ``z_true``: its noiseless value. ``track_ids``: the landmark (track) of each row
    where a feature can be tracked more than once (the VO room; rows sorted by it), None where the
    feature is the track (VINS); ``outlier``: rows replaced by a random image point, or None.
    """

    feature_ids: np.ndarray  # (m,) int64, index into the simulation's points
    z: np.ndarray
    z_true: np.ndarray
    track_ids: np.ndarray | None = None  # (m,) int64
    outlier: np.ndarray | None = None  # (m,) bool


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


class VoBackend(Protocol):
    """What a VO estimator back end offers the simulation driver (``sims.vo_run``).

    ``step`` is called once per frame ``k`` (keys from ``gtsam.symbol_shorthand``:
    ``X(k)`` poses, ``L(j)`` landmarks) with the new pose's initial guess, the
    initial guesses of landmarks first seen now, and the new measurements (which
    may include earlier poses' observations of a newly initialized landmark).
    It optimizes and, when the window is full, marginalizes. It returns the wall
    time of optimization plus marginalization in milliseconds.
    """

    def step(self, k: int, pose_key: int, pose_guess: gtsam.Pose3,
             new_landmarks: dict[int, np.ndarray], measurements: list[Measurement]) -> float: ...

    def pose(self, key: int) -> gtsam.Pose3:
        """Current estimate of an active (or, for BATCH, any) pose."""

    def point(self, key: int) -> np.ndarray:
        """Current estimate of an active landmark (world frame)."""

    def covariance(self, key: int) -> np.ndarray:
        """6x6 marginal covariance of a pose in GTSAM's chart at its estimate, order [rot, trans]."""
