"""Our smoother as a VINS back end (:class:`fejgraph.backends.protocol.VinsBackend`): FEJ / STANDARD / FIXED on
:class:`fejgraph.engine.Smoother` with a marginalization policy, and its camera and window schedule.

- **window** (:class:`WindowSchedule`): the back end keeps ``window`` clones after each marginalization
  and marginalizes the ``clones`` (N) oldest together when it holds ``window + N``, i.e. every N frames,
  so every optimization spans ``window + 1 .. window + N`` clones. ``window = 10`` (1 s at 10 Hz): on
  Gore a point stays in view 13 frames on average (median 10, 90th percentile 30), about the window's
  length, and it is the clone count of OpenVINS's defaults (11); longer windows cost more per step.
- **ended tracks** (``ended_tracks``, DROP and CKLAM only): a feature the newest frame does not observe
  has ended its track. ``"marginalize"``: when a leaving clone observes it, it leaves the state with
  the clone, marginalized with all its measurements (the prior reaches the clones that saw it, never a
  landmark); ``"remain"``: it stays while a remaining clone observes it and loses one measurement per
  marginalization, so with one clone no visual information ever reaches the prior (:mod:`fejgraph.policies`).
- landmarks it removes (marginalized by MARG or by KEEP's track end, or discarded as degenerate) are
  reported by ``pop_removed``, so that the front end starts a new landmark at the feature's next observation.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np

from custom_factors.imu import ImuKeys
from fejgraph.backends.factors import VinsFactorBuilder, new_vins_values
from fejgraph.backends.lm import optimize as optimize_core, study_lm_settings
from fejgraph.covariance import recover_covariance
from fejgraph.engine import Smoother
from fejgraph.engine.blas import blas_limit
from fejgraph.observability import DIRECTIONS, ObservabilityMonitor
from fejgraph.policies import Policy, marginalize_clones, prune_weak_landmarks
from fejgraph.validation import Choices
from fejgraph.variants import Variant

__all__ = ["DEFAULT_WINDOW", "ENDED_TRACKS", "DEFAULT_ENDED_TRACKS", "VinsCamera", "WindowSchedule", "BackendStats",
           "SmootherVinsBackend"]

DEFAULT_WINDOW = 10
#: What DROP and CKLAM do with a landmark whose track has ended (module docstring).
ENDED_TRACKS = Choices("ended_tracks", {
    "marginalize": "it leaves the state with the leaving clone that observes it, all its measurements marginalized",
    "remain": "it stays while a remaining clone observes it and loses the leaving clones' measurements",
}, default="marginalize")
DEFAULT_ENDED_TRACKS = ENDED_TRACKS.default


@dataclass(frozen=True)
class VinsCamera:
    """Camera-IMU extrinsic and the normalized-coordinate noise ``(sigma_px / fx, sigma_px / fy)``."""

    T_body_cam: np.ndarray
    sigma_norm: np.ndarray

    @classmethod
    def from_dataset(cls, ds) -> "VinsCamera":
        """The camera of a simulated VINS run (:class:`sims.vins.VinsDataset`: its config's extrinsic,
        pixel noise and focal lengths)."""
        c = ds.config
        return cls(c.T_imu_cam_matrix, np.array([c.noise_px / c.fx, c.noise_px / c.fy]))


@dataclass(frozen=True)
class WindowSchedule:
    """Shifting window: keep ``window`` clones, marginalize the ``clones`` oldest when ``window + clones`` are active."""

    window: int = DEFAULT_WINDOW
    clones: int = 1

    def __post_init__(self):
        if self.window < 1 or self.clones < 1:
            raise ValueError(f"window and clones must be >= 1, got {self.window}, {self.clones}")

    def due(self, n_active: int) -> bool:
        return n_active >= self.window + self.clones


@dataclass
class BackendStats:
    marginalizations: int = 0
    landmarks_marginalized: int = 0
    landmarks_discarded: int = 0
    duplicates: int = 0
    dropped_measurements: int = 0
    fallbacks: int = 0
    landmarks_pruned: int = 0
    lm_iterations: int = 0
    covariance_fallbacks: int = 0
    covariance_landmarks_ignored: int = 0
    lm_retries: int = 0               #: engine core: optimizations repeated (on QR, then larger lambda: fejgraph.backends.lm.optimize)

    def count(self, res) -> None:
        """Add one policy marginalization (:class:`fejgraph.policies.PolicyMarginalization`)."""
        self.marginalizations += 1
        self.landmarks_marginalized += len(res.landmarks_marginalized)
        self.landmarks_discarded += len(res.landmarks_discarded)
        self.duplicates += len(res.duplicates)
        self.dropped_measurements += res.dropped_measurements
        self.fallbacks += int(res.fallback)


class SmootherVinsBackend:
    """Our smoother :class:`fejgraph.engine.Smoother` (FEJ, STANDARD or FIXED) with a marginalization
    policy (:mod:`fejgraph.policies`), on GTSAM's native factors
    (:class:`fejgraph.backends.factors.VinsFactorBuilder`: ``GenericProjectionFactorCal3_S2`` in normalized
    coordinates through the camera-IMU extrinsic, ``CombinedImuFactor``, priors).

    ``variant`` (a :class:`~fejgraph.variants.Variant` or its name): FEJ, STANDARD or FIXED (the Markov
    blanket of every marginalization held at its value then, FE-VO). BATCH and GTSAM's smoothers are other back ends.
    Each step: insert, optimize (:func:`fejgraph.backends.lm.optimize`), marginalize when the schedule says so
    (:func:`fejgraph.policies.marginalize_clones`), then discard any landmark left under-constrained
    (:func:`fejgraph.policies.prune_weak_landmarks`); all of it is timed. The covariance is
    :func:`fejgraph.covariance.recover_covariance`. ``lm``: the core's settings (default
    :func:`fejgraph.backends.lm.study_lm_settings`)."""

    def __init__(self, variant: Variant | str, policy: Policy | str, camera: VinsCamera,
                 schedule: WindowSchedule = WindowSchedule(), lm=None, ended_tracks: str = DEFAULT_ENDED_TRACKS):
        self.variant = _backend_variant(variant)
        self.policy = Policy.parse(policy)
        self.schedule = schedule
        self.ended_tracks = ENDED_TRACKS.check(ended_tracks)
        self.monitor = ObservabilityMonitor(DIRECTIONS["vins"])
        self.clones: list[ImuKeys] = []
        self.stats = BackendStats()
        self._removed: set[int] = set()
        self.lm = study_lm_settings() if lm is None else lm
        self.core = Smoother(self.variant, self.lm)
        self.core.monitor = self.monitor
        self.factors = VinsFactorBuilder(camera)

    @property
    def smoother(self) -> Smoother:
        return self.core

    def step(self, k: int, keys: ImuKeys, guess, new_landmarks: dict, measurements: list) -> float:
        core = self.core
        graph = self.factors.graph(measurements)
        core.insert(new_vins_values(keys, guess, new_landmarks))
        core.add_factors([graph.at(i) for i in range(graph.size())])
        self.clones.append(keys)
        t0 = time.perf_counter()
        with blas_limit(1):
            res, retries = optimize_core(core, self.lm)
            self.stats.lm_iterations += res.iterations
            self.stats.lm_retries += retries
            self._marginalize_due(keys)
        return (time.perf_counter() - t0) * 1e3

    def is_active(self, key: int) -> bool:
        return self.core.exists(key)

    def pose(self, key: int) -> gtsam.Pose3:
        return self.core.estimate(key)

    def velocity(self, key: int) -> np.ndarray:
        return np.asarray(self.core.estimate(key), float)

    def bias(self, key: int) -> gtsam.imuBias.ConstantBias:
        return self.core.estimate(key)

    def landmark(self, key: int) -> np.ndarray:
        return np.asarray(self.core.estimate(key), float)

    def covariance(self, key: int) -> np.ndarray:
        """:func:`fejgraph.covariance.recover_covariance`; its recoveries counted in ``stats.covariance_fallbacks``
        (steps 2 and 3) and ``stats.covariance_landmarks_ignored``."""
        with blas_limit(1):
            C, how = recover_covariance(self.core, key)
        if how.step > 1:
            self.stats.covariance_fallbacks += 1
            self.stats.covariance_landmarks_ignored += how.landmarks_ignored
        return C

    def _marginalize_due(self, keys: ImuKeys) -> None:
        """Marginalize the schedule's oldest clones when it says so, then discard the landmarks left
        under-constrained."""
        if self.schedule.due(len(self.clones)):
            n = self.schedule.clones
            res = marginalize_clones(self.core, self.policy, [tuple(c) for c in self.clones[:n]],
                              tracking=_tracking(self.ended_tracks, keys))
            del self.clones[:n]
            self._removed.update(res.landmarks_removed)
            self.stats.count(res)
        weak = prune_weak_landmarks(self.core)
        self._removed.update(weak)
        self.stats.landmarks_pruned += len(weak)

    def pop_removed(self) -> set[int]:
        out, self._removed = self._removed, set()
        return out

    def diagnostics(self) -> dict:
        """Counts, and the observability monitor's injected information per marginalization
        (:class:`fejgraph.observability.ObservabilityMonitor`)."""
        return {**vars(self.stats), "spurious_information": self.monitor.series()}


def _tracking(ended_tracks: str, keys: ImuKeys):
    """The policy's ``tracking`` argument: the newest clone's pose when ended tracks leave the state."""
    return (keys.pose,) if ended_tracks == "marginalize" else None


def _backend_variant(variant) -> Variant:
    if isinstance(variant, bool):
        raise TypeError("variant must be a Variant or its name (fej, standard, fixed), not a bool")
    v = variant if isinstance(variant, Variant) else Variant.parse(variant)
    if v not in (Variant.FEJ, Variant.STANDARD, Variant.FIXED):
        raise ValueError(f"the VINS smoother back end runs fej, standard or fixed, not {v.value!r}")
    return v
