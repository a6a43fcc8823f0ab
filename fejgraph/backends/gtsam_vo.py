"""VO back ends on GTSAM's own smoothers with native factors: LOCK and the BATCH reference.

Each class implements :class:`fejgraph.backends.protocol.VoBackend`. Measurements become
native GTSAM factors (:class:`fejgraph.backends.factors.GtsamFactorBuilder`) with the models of
:mod:`fejgraph.backends.measurements`.

GTSAM's defaults are kept: cheirality checks off (a point behind the camera gives
a zero Jacobian silently, DESIGN.md). Time stamps are the integer step ``k``;
the lag is ``window - 0.5`` so that exactly ``window`` poses stay active. Every
landmark is re-stamped with ``k`` whenever it is observed, or the smoother would
marginalize it while newer poses still see it.

``step`` returns the wall time of the smoother's update calls only (optimization
plus marginalization; no covariance recovery). GTSAM failures are re-raised as
typed fejgraph errors, chained from the original (:func:`fejgraph.gtsam_smoothers.gtsam_errors`);
after an error the back end's state is undefined: start a new one.
"""
from __future__ import annotations

from contextlib import contextmanager

import gtsam
import numpy as np

from fejgraph.errors import (DuplicateKeyError, MarginalizedKeyError, UnderconstrainedError, UnknownKeyError,
                             key_name)
from fejgraph.gtsam_smoothers import (batch_fixed_lag_covariance, fixed_lag_update, gtsam_errors, isam2_update,
                                      make_isam2_params, make_lm_params, marginal_covariance)
from fejgraph.backends.factors import GtsamFactorBuilder, measurement_keys, new_values, observed_landmarks
from fejgraph.backends.measurements import CameraModel, Measurement

__all__ = ["LockBatchBackend", "LockIncrementalBackend", "LmBatchBackend", "Isam2BatchBackend"]


class _GtsamBackend:
    """Shared bookkeeping of a GTSAM smoother ``smoother``: key checks, factor building, the step, queries."""

    def __init__(self, camera_model: CameraModel, smoother):
        self.factors = GtsamFactorBuilder(camera_model)
        self.smoother = smoother
        self._ever: set[int] = set()  # every key ever inserted

    def _active_keys(self) -> set[int]:
        raise NotImplementedError

    def _update(self, k: int, pose_key: int, new_landmarks, measurements, graph, values) -> float:
        """Hand one frame's factors and new values to the smoother; the wall time in ms."""
        raise NotImplementedError

    def step(self, k: int, pose_key: int, pose_guess: gtsam.Pose3,
             new_landmarks: dict[int, np.ndarray], measurements: list[Measurement]) -> float:
        self._check(pose_key, new_landmarks, measurements)
        graph = self.factors.graph(measurements)
        values = new_values(pose_key, pose_guess, new_landmarks)
        ms = self._update(k, pose_key, new_landmarks, measurements, graph, values)
        self._ever |= {pose_key, *new_landmarks}
        return ms

    def pose(self, key: int) -> gtsam.Pose3:
        with self._query(key):
            return self.smoother.calculateEstimatePose3(key)

    def point(self, key: int) -> np.ndarray:
        with self._query(key):
            return np.asarray(self.smoother.calculateEstimatePoint3(key))

    def _check(self, pose_key, new_landmarks, measurements) -> None:
        """Keys of the new factors must be active or new; each new landmark must be measured now."""
        new = {pose_key, *new_landmarks}
        dup = new & self._ever
        if dup:
            raise DuplicateKeyError(f"key {key_name(min(dup))} was already inserted")
        known = self._active_keys() | new
        for m in measurements:
            for k in measurement_keys(m):
                if k not in known:
                    err = MarginalizedKeyError if k in self._ever else UnknownKeyError
                    raise err(f"{type(m).__name__} touches key {key_name(k)}, which is "
                              + ("already marginalized" if k in self._ever else "not in the estimator"))
        unmeasured = set(new_landmarks) - observed_landmarks(measurements)
        if unmeasured:
            k = min(unmeasured)
            raise UnderconstrainedError(f"new landmark {key_name(k)} has no measurement in this step", (k,))

    @contextmanager
    def _query(self, key: int):
        """GTSAM errors as typed ones; a missing key that was once inserted is reported as marginalized."""
        try:
            with gtsam_errors(key):
                yield
        except UnknownKeyError as exc:
            if key in self._ever and not isinstance(exc, MarginalizedKeyError):
                raise MarginalizedKeyError(f"key {key_name(key)} was marginalized out of the window") from exc
            raise


class _FixedLagBackend(_GtsamBackend):
    """A GTSAM fixed-lag smoother with integer stamps and lag ``window - 0.5``."""

    def __init__(self, camera_model: CameraModel, window: int, smoother, extra_updates: int = 0):
        super().__init__(camera_model, smoother)
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window = int(window)
        self.extra_updates = int(extra_updates)

    def _active_keys(self) -> set[int]:
        return set(self.smoother.timestamps().keys())

    def _update(self, k: int, pose_key: int, new_landmarks, measurements, graph, values) -> float:
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        t = float(k)
        stamps[pose_key] = t
        for lk in set(new_landmarks) | observed_landmarks(measurements):
            stamps[lk] = t  # re-stamp: a landmark in use must not expire
        return fixed_lag_update(self.smoother, graph, values, stamps, self.extra_updates)


class LockBatchBackend(_FixedLagBackend):
    """LOCK: ``gtsam.BatchFixedLagSmoother`` (LM, GTSAM's default parameters) as it is.

    ``pose``: ``calculateEstimatePose3`` (linearization point retracted by delta).
    ``covariance``: :func:`fejgraph.gtsam_smoothers.batch_fixed_lag_covariance`, i.e.
    ``gtsam.Marginals`` on the window's factors at ``getLinearizationPoint()``, in
    the chart at that point (equal to the estimate for keys in no marginal factor).
    """

    def __init__(self, camera_model: CameraModel, window: int = 40, lm_params: gtsam.LevenbergMarquardtParams | None = None):
        params = lm_params if lm_params is not None else make_lm_params()
        super().__init__(camera_model, window, gtsam.BatchFixedLagSmoother(window - 0.5, params))

    def covariance(self, key: int) -> np.ndarray:
        with self._query(key):
            return batch_fixed_lag_covariance(self.smoother, key)


class LockIncrementalBackend(_FixedLagBackend):
    """LOCK: ``gtsam.IncrementalFixedLagSmoother`` (iSAM2 with leaf marginalization) as it is.

    iSAM2 parameters: :func:`make_isam2_params` (Dogleg, relinearize every update when
    ``max |delta| >= relinearize_threshold``). GTSAM does one iSAM2 step per update;
    ``extra_updates`` empty ``update()`` calls iterate further (they add nothing and
    marginalize nothing: no stamp is newer). ``covariance``: the smoother's
    ``marginalCovariance`` (iSAM2's Bayes tree, at its linearization point). The
    ``FixedLagSmootherResult`` it returns is not filled in, so it is not read.
    """

    def __init__(self, camera_model: CameraModel, window: int = 40, relinearize_threshold: float = 0.01,
                 extra_updates: int = 1, isam2_params: gtsam.ISAM2Params | None = None):
        params = isam2_params if isam2_params is not None else make_isam2_params(relinearize_threshold, 1, dogleg=True)
        super().__init__(camera_model, window, gtsam.IncrementalFixedLagSmoother(window - 0.5, params),
                         extra_updates=extra_updates)

    def covariance(self, key: int) -> np.ndarray:
        with self._query(key):
            return marginal_covariance(self.smoother, key)


class LmBatchBackend(_FixedLagBackend):
    """BATCH reference: Levenberg-Marquardt over the whole history, warm-started, every step.

    A ``gtsam.BatchFixedLagSmoother`` with an infinite lag: it never marginalizes, so
    each update relinearizes every factor at the current estimate and iterates LM to
    GTSAM's default tolerances (the same LM code as :class:`LockBatchBackend`, which
    then differs only by marginalization). ``covariance``: ``gtsam.Marginals`` of the
    whole graph at the estimate. Cost grows with the history.
    """

    def __init__(self, camera_model: CameraModel, lm_params: gtsam.LevenbergMarquardtParams | None = None):
        params = lm_params if lm_params is not None else make_lm_params()
        super().__init__(camera_model, 1, gtsam.BatchFixedLagSmoother(float("inf"), params))
        self.window = None

    def _active_keys(self) -> set[int]:
        return self._ever

    def covariance(self, key: int) -> np.ndarray:
        with self._query(key):
            return batch_fixed_lag_covariance(self.smoother, key)


class Isam2BatchBackend(_GtsamBackend):
    """BATCH reference: iSAM2 over the whole history, every variable relinearized at every update.

    ``relinearize_threshold=0`` with ``relinearizeSkip=1`` relinearizes all variables at
    each update, so each update is one (Dogleg-damped) Gauss-Newton iteration of the full
    batch problem at the latest estimate. After the update with the new frame, empty
    updates follow until the step ``max |delta|`` falls below ``delta_tol`` or
    ``max_updates`` updates ran in all. Gauss-Newton converges only linearly on these
    weak-depth landmarks: on an 8 s stereo run the newest pose ends 0.10 sigma from the
    full-graph optimum with 3 updates per frame, 0.01 with 5, 1e-4 with 10 (the tolerance
    rarely stops it early). :class:`LmBatchBackend` converges to LM's tolerance at
    similar cost and is the reference to prefer. ``covariance``: iSAM2's ``marginalCovariance`` at its
    linearization point, which differs from the estimate by the last (small) delta.
    """

    def __init__(self, camera_model: CameraModel, relinearize_threshold: float = 0.0, max_updates: int = 5,
                 delta_tol: float = 1e-4, isam2_params: gtsam.ISAM2Params | None = None):
        params = isam2_params if isam2_params is not None else make_isam2_params(relinearize_threshold, 1, dogleg=True)
        super().__init__(camera_model, gtsam.ISAM2(params))
        self.max_updates = int(max_updates)
        self.delta_tol = float(delta_tol)
        self.last_updates = 0  # updates run in the last step

    def _active_keys(self) -> set[int]:
        return self._ever

    def _update(self, k: int, pose_key: int, new_landmarks, measurements, graph, values) -> float:
        ms, self.last_updates = isam2_update(self.smoother, graph, values, self.max_updates, self.delta_tol)
        return ms

    def covariance(self, key: int) -> np.ndarray:
        with self._query(key):
            return marginal_covariance(self.smoother, key)
