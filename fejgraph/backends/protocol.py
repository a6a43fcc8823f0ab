"""What an estimator back end offers the drivers: the simulations' (``sims.vo_run``, ``sims.vins_run``) and
the real-data runs' (``realdata``). Every back end of :mod:`fejgraph.backends` implements one of these."""
from __future__ import annotations

from typing import Protocol

import gtsam
import numpy as np

from custom_factors.imu import ImuKeys
from fejgraph.backends.measurements import Measurement

__all__ = ["VoBackend", "VinsBackend"]


class VoBackend(Protocol):
    """A VO back end (:class:`fejgraph.backends.vo.SmootherVoBackend`, :mod:`fejgraph.backends.gtsam_vo`).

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


class VinsBackend(Protocol):
    """A VINS back end (:class:`fejgraph.backends.vins.SmootherVinsBackend`, :mod:`fejgraph.backends.gtsam_vins`).

    ``step`` is called once per frame ``k`` with the new clone's keys, its guess ``(pose, velocity,
    bias)``, the initial guesses of landmarks first seen now and the new measurements (IMU, priors,
    :class:`~fejgraph.backends.measurements.MonoObs`); it optimizes and marginalizes as its window says,
    and returns the wall time of both in milliseconds. Landmarks it removed since the last call are
    returned once by ``pop_removed`` (the front end forgets their tracks).
    """

    def step(self, k: int, keys: ImuKeys, guess: tuple, new_landmarks: dict[int, np.ndarray],
             measurements: list) -> float: ...

    def is_active(self, key: int) -> bool:
        """Whether ``key`` is in the window."""

    def pose(self, key: int) -> gtsam.Pose3: ...

    def velocity(self, key: int) -> np.ndarray: ...

    def bias(self, key: int) -> gtsam.imuBias.ConstantBias: ...

    def landmark(self, key: int) -> np.ndarray:
        """Current estimate of an active landmark (world frame)."""

    def covariance(self, key: int) -> np.ndarray:
        """6x6 marginal covariance of a pose in GTSAM's chart at its estimate, order [rot, trans]."""

    def pop_removed(self) -> set[int]: ...
