"""VINS back ends on GTSAM's own smoothers with native factors: LOCK and the BATCH reference.

They take exactly the measurement records of :mod:`fejgraph.backends.measurements` and offer the same
interface as :class:`fejgraph.backends.vins.SmootherVinsBackend` (:class:`fejgraph.backends.protocol.VinsBackend`).
Records become native factors (:class:`fejgraph.backends.factors.VinsFactorBuilder`):

- ``ImuObs`` -> ``CombinedImuFactor(X(i), V(i), X(j), V(j), B(i), B(j), pim)``;
- ``StatePrior`` -> ``PriorFactorPose3``, ``PriorFactorVector``, ``PriorFactorConstantBias``;
- ``VelocityPrior`` -> ``PriorFactorVector``;
- ``MonoObs`` -> ``GenericProjectionFactorCal3_S2(z, Diagonal(sigma / fx, sigma / fy), X, L,
  Cal3_S2(1, 1, 0, 0, 0), body_P_sensor = T_body_cam)``: normalized coordinates through the
  camera-IMU extrinsic, the model of :class:`custom_factors.kernels.MonoProjection`.
  GTSAM's default cheirality handling is kept (a point behind the camera gives a zero
  Jacobian silently); the front end's depth gate keeps such points out.

**LOCK** (``BatchFixedLagSmoother`` / ``IncrementalFixedLagSmoother``, run as they are) with
the window of :class:`fejgraph.backends.vins.WindowSchedule`: ``window`` clones kept, the ``N`` oldest
marginalized together every ``N`` frames, landmarks marginalized when no active clone sees
them (KEEP's rule, which is what a fixed-lag smoother does with re-stamped landmarks).
GTSAM marginalizes every key whose stamp is below ``current - lag``, ``current`` being the
largest stamp, after optimizing. Stamps are integers in *blocks* of N clones:

- clone ``i`` (its X, V, B) and every landmark it observes carry ``i // N``;
- the newest clone ``k`` carries ``F(k) + Lam`` with ``F(k) = floor((k - window + 1) / N)``
  (it is re-stamped to ``k // N`` at the next frame), ``Lam = ceil(window / N) + 2``, which
  keeps it the largest stamp; the lag is ``Lam + 0.5``.

Then at frame ``k`` exactly the blocks below ``F(k)`` are gone: with N = 1 the clones
``0 .. k - window`` (``window`` clones remain, ``window + 1`` were optimized), and with
N > 1 the N oldest clones at once at the frames where :class:`WindowSchedule` says so.

**BATCH**: ``gtsam.ISAM2`` over the whole history: Dogleg, GTSAM's default relinearization
(threshold 0.1, every 10th update), QR factorization, one extra update when the step is not
small. (With threshold 0.01 at every update and Cholesky it stopped with
``IndeterminantLinearSystem`` 16 s into a 20 s builtin run, the gyro-bias random walk making
the system too poorly conditioned for squared elimination; threshold 0.01 with QR ran at
0.9 s per step.)

``step`` returns the wall time of the smoother's update calls (optimization plus
marginalization; no covariance recovery). GTSAM errors are re-raised as typed fejgraph
errors (:func:`fejgraph.gtsam_smoothers.gtsam_errors`); the back end is then unusable.
"""
from __future__ import annotations

import math

import gtsam
import numpy as np

from custom_factors.imu import ImuKeys
from fejgraph.backends.factors import VinsFactorBuilder, new_vins_values, observed_landmarks
from fejgraph.backends.vins import VinsCamera, WindowSchedule
from fejgraph.gtsam_smoothers import (batch_fixed_lag_covariance, fixed_lag_update, gtsam_errors, isam2_update,
                                      make_isam2_params, make_lm_params, marginal_covariance)

__all__ = ["LockBatchVinsBackend", "LockIncrementalVinsBackend", "Isam2BatchVinsBackend"]


class _GtsamVinsBackend:
    """Estimate queries shared by the GTSAM back ends (``self.smoother`` answers ``calculateEstimate*``)."""

    smoother = None

    def __init__(self, camera: VinsCamera):
        self.factors = VinsFactorBuilder(camera)
        self._landmarks: set[int] = set()
        self._active: set[int] | None = None

    def _active_keys(self) -> set[int]:
        raise NotImplementedError

    def is_active(self, key: int) -> bool:
        if self._active is None:
            self._active = self._active_keys()
        return key in self._active

    def pop_removed(self) -> set[int]:
        gone = {k for k in self._landmarks if not self.is_active(k)}
        self._landmarks -= gone
        return gone

    def pose(self, key: int) -> gtsam.Pose3:
        with gtsam_errors():
            return self.smoother.calculateEstimatePose3(key)

    def velocity(self, key: int) -> np.ndarray:
        with gtsam_errors():
            return np.asarray(self.smoother.calculateEstimateVector(key), float)

    def bias(self, key: int) -> gtsam.imuBias.ConstantBias:
        with gtsam_errors():
            return self.smoother.calculateEstimateConstantBias(key)

    def landmark(self, key: int) -> np.ndarray:
        with gtsam_errors():
            return np.asarray(self.smoother.calculateEstimatePoint3(key), float)


class _LockVinsBackend(_GtsamVinsBackend):
    """A GTSAM fixed-lag smoother with the block stamps of the module docstring."""

    def __init__(self, camera: VinsCamera, schedule: WindowSchedule, make_smoother, extra_updates: int = 0):
        super().__init__(camera)
        self.schedule = schedule
        W, N = schedule.window, schedule.clones
        self._lam = math.ceil(W / N) + 2
        self.lag = self._lam + 0.5
        self.smoother = make_smoother(self.lag)
        self.extra_updates = int(extra_updates)

    def _active_keys(self) -> set[int]:
        return set(self.smoother.timestamps().keys())

    def stamps(self, k: int) -> tuple[float, float]:
        """(stamp of the newest clone ``k``, stamp of clone ``k`` and its landmarks from frame ``k + 1`` on)."""
        W, N = self.schedule.window, self.schedule.clones
        return float((k - W + 1) // N + self._lam), float(k // N)

    def step(self, k: int, keys: ImuKeys, guess, new_landmarks: dict, measurements: list) -> float:
        graph = self.factors.graph(measurements)
        values = new_vins_values(keys, guess, new_landmarks)
        newest, block = self.stamps(k)
        ts = gtsam.FixedLagSmootherKeyTimestampMap()
        for key in keys:
            ts[key] = newest
        if k > 0:
            for key in ImuKeys.at(k - 1):
                ts[key] = float((k - 1) // self.schedule.clones)
        seen = set(new_landmarks) | observed_landmarks(measurements)
        for lk in seen:
            ts[lk] = block
        ms = fixed_lag_update(self.smoother, graph, values, ts, self.extra_updates)
        self._landmarks |= seen
        self._active = None
        return ms


class LockBatchVinsBackend(_LockVinsBackend):
    """LOCK: ``gtsam.BatchFixedLagSmoother`` (LM, GTSAM's default parameters).

    ``covariance``: :func:`fejgraph.gtsam_smoothers.batch_fixed_lag_covariance` (``Marginals`` on
    the window's factors at the linearization point).
    """

    def __init__(self, camera: VinsCamera, schedule: WindowSchedule = WindowSchedule(),
                 lm_params: gtsam.LevenbergMarquardtParams | None = None):
        params = lm_params if lm_params is not None else make_lm_params()
        super().__init__(camera, schedule, lambda lag: gtsam.BatchFixedLagSmoother(lag, params))

    def covariance(self, key: int) -> np.ndarray:
        return batch_fixed_lag_covariance(self.smoother, key)


class LockIncrementalVinsBackend(_LockVinsBackend):
    """LOCK: ``gtsam.IncrementalFixedLagSmoother`` (iSAM2, Dogleg, relinearization threshold 0.01,
    one extra empty update per frame). ``covariance``: its ``marginalCovariance``."""

    def __init__(self, camera: VinsCamera, schedule: WindowSchedule = WindowSchedule(),
                 isam2_params: gtsam.ISAM2Params | None = None, extra_updates: int = 1):
        params = isam2_params if isam2_params is not None else make_isam2_params(0.01, 1, dogleg=True)
        super().__init__(camera, schedule, lambda lag: gtsam.IncrementalFixedLagSmoother(lag, params),
                         extra_updates=extra_updates)

    def covariance(self, key: int) -> np.ndarray:
        return marginal_covariance(self.smoother, key)


class Isam2BatchVinsBackend(_GtsamVinsBackend):
    """BATCH: ``gtsam.ISAM2`` over the whole history (see the module docstring); after the frame's
    update, empty updates follow while ``max |delta| > delta_tol``, at most ``max_updates`` in all.
    Nothing is ever marginalized. ``covariance``: iSAM2's ``marginalCovariance``."""

    def __init__(self, camera: VinsCamera, relinearize_threshold: float = 0.1, relinearize_skip: int = 10,
                 max_updates: int = 2, delta_tol: float = 1e-5, factorization: str = "QR",
                 isam2_params: gtsam.ISAM2Params | None = None):
        super().__init__(camera)
        if isam2_params is None:
            params = make_isam2_params(relinearize_threshold, relinearize_skip, dogleg=True)
            params.setFactorization(factorization)
        else:
            params = isam2_params
        self.smoother = gtsam.ISAM2(params)
        self.max_updates, self.delta_tol = int(max_updates), float(delta_tol)
        self._ever: set[int] = set()

    def _active_keys(self) -> set[int]:
        return self._ever

    def step(self, k: int, keys: ImuKeys, guess, new_landmarks: dict, measurements: list) -> float:
        graph = self.factors.graph(measurements)
        values = new_vins_values(keys, guess, new_landmarks)
        ms, _ = isam2_update(self.smoother, graph, values, self.max_updates, self.delta_tol)
        self._ever |= {*keys, *new_landmarks}
        return ms

    def pop_removed(self) -> set[int]:
        return set()

    def covariance(self, key: int) -> np.ndarray:
        return marginal_covariance(self.smoother, key)
