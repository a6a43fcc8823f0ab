"""Our smoother as a VO back end (:class:`fejgraph.backends.protocol.VoBackend`): FEJ / STANDARD / FIXED /
BATCH on :class:`fejgraph.engine.Smoother`, KEEP policy."""
from __future__ import annotations

import time

import gtsam
import numpy as np

from fejgraph.backends.factors import GtsamFactorBuilder
from fejgraph.backends.lm import optimize as optimize_core, study_lm_settings
from fejgraph.backends.measurements import CameraModel, MonoObs, StereoObs
from fejgraph.covariance import recover_covariance
from fejgraph.engine import Smoother
from fejgraph.engine.blas import blas_limit
from fejgraph.engine.marginalize import keep_retire
from fejgraph.landmarks import landmark_information
from fejgraph.observability import DIRECTIONS, ObservabilityMonitor
from fejgraph.policies import keep_marginalize
from fejgraph.robust import robust_kernel
from fejgraph.variants import Variant

__all__ = ["SmootherVoBackend"]


class SmootherVoBackend:
    """Our smoother :class:`fejgraph.engine.Smoother` (FEJ / STANDARD / FIXED / BATCH) with the KEEP
    policy, on GTSAM's native factors (:class:`fejgraph.backends.factors.GtsamFactorBuilder`: stereo
    ``GenericStereoFactor3D``, mono ``GenericProjectionFactorCal3_S2`` in normalized coordinates, the
    models of :mod:`fejgraph.backends.measurements`). ``robust`` wraps the vision factors' noise in GTSAM's robust
    model with :func:`fejgraph.robust.robust_kernel`'s threshold. ``keep``: how KEEP marginalizes the
    leaving pose, by elimination (``"eliminate"``: a prior dense over the landmarks it shares with the
    window) or by retiring it (``"retire"``, :func:`fejgraph.engine.marginalize.keep_retire`: the same
    information without that prior; elimination where retiring does not apply)."""

    keep: str = "eliminate"

    def __init__(self, variant: Variant, camera: CameraModel, mono: bool, window: int | None = 40,
                 lm=None, robust=None):
        self.variant = variant
        self.window = None if variant is Variant.BATCH else window
        self.lm = study_lm_settings() if lm is None else lm
        self.core = Smoother(variant, self.lm)
        self.monitor = self.core.monitor = ObservabilityMonitor(DIRECTIONS["vo"])
        self.factors = GtsamFactorBuilder(camera)
        kernel = robust_kernel(robust, 2 if mono else 3)
        self._robust = None if kernel is None else kernel.gtsam()
        self.poses: list[int] = []
        self._cov = None   #: (key, covariance, window version, estimate) taken before the last slide

    @property
    def smoother(self) -> Smoother:
        return self.core

    def _factor(self, m):
        f = self.factors.factor(m)
        if self._robust is not None and isinstance(m, (StereoObs, MonoObs)):
            f = f.cloneWithNewNoiseModel(gtsam.noiseModel.Robust.Create(self._robust, f.noiseModel()))
        return f

    def step(self, k, pose_key, pose_guess, new_landmarks, measurements) -> float:
        core = self.core
        vals = gtsam.Values()
        vals.insert(pose_key, pose_guess)
        for key, p in new_landmarks.items():
            vals.insert(key, gtsam.Point3(*np.asarray(p, float)))
        core.insert(vals)
        self.poses.append(pose_key)
        core.add_factors([self._factor(m) for m in measurements])
        t0 = time.perf_counter()
        with blas_limit(1):
            optimize_core(core, self.lm)
            t_cov = time.perf_counter()
            self._cov = None
            if self._covariance_before_slide():
                self._cov = (pose_key, recover_covariance(core, pose_key)[0])
            t_cov = time.perf_counter() - t_cov
            self.slide(k)
        if self._cov is not None:   # valid while the window and its estimate stay as the slide left them
            self._cov = self._cov + (core.version, core.values)
        return (time.perf_counter() - t0 - t_cov) * 1e3

    def _covariance_before_slide(self) -> bool:
        """Whether the newest pose's covariance may be taken before :meth:`slide` (outside the step's time):
        under KEEP with FEJ or STANDARD, marginalizing ``x_M`` replaces its factors by their Schur
        complement at the same linearization point (the new first estimates are the estimates the
        Jacobians were already evaluated at), so the information of the remaining keys, and the
        covariance, are the same up to round-off, and the window's factorization is reused."""
        return (type(self).slide is SmootherVoBackend.slide and self.variant in (Variant.FEJ, Variant.STANDARD)
                and self.window is not None and len(self.poses) > self.window)

    def slide(self, k: int) -> None:
        """After the optimization of frame ``k``: marginalize the oldest pose (KEEP) once the window is full.
        Subclasses change what leaves the window and how (:mod:`fejgraph.backends.vo_fixed`,
        :mod:`fejgraph.backends.vo_landmark_exit`)."""
        if self.window is not None and len(self.poses) > self.window:
            clone = self.poses.pop(0)
            if self.keep == "retire" and keep_retire(self.core, [clone]) is not None:
                return
            keep_marginalize(self.core, [clone])

    def pose(self, key) -> gtsam.Pose3:
        return self.core.estimate(key)

    def point(self, key) -> np.ndarray:
        return np.asarray(self.core.estimate(key), float)

    def covariance(self, key) -> np.ndarray:
        cached = self._cov
        if cached is not None and cached[0] == key and cached[2] == self.core.version and cached[3] is self.core.values:
            return cached[1]
        with blas_limit(1):
            return recover_covariance(self.core, key)[0]

    def landmark_covariances(self, keys) -> np.ndarray:
        """(N, 3, 3) covariance of each landmark given the poses: the inverse of the information of its
        vision factors at the current estimate (:func:`fejgraph.landmarks.landmark_information`)."""
        info = landmark_information(self.core, keys)
        return np.linalg.inv(np.stack([info[int(k)] for k in keys]))

    def diagnostics(self) -> dict:
        """The observability monitor's injected information per marginalization
        (:class:`fejgraph.observability.ObservabilityMonitor`)."""
        return {"spurious_information": self.monitor.series()}
