"""VINS simulation driver: one front end shared by every back end, and our smoother as a back end.

Front end (the same for all back ends, so all see the same measurements):

- **start**: clone 0 at the dataset's perturbed initial state ``init`` with the matching
  priors (pose ``[0.017 rad, 0.05 m]``, velocity ``0.01 m/s``, bias; OpenVINS's sigmas,
  :func:`custom_factors.imu.initial_prior_factors`). The gauge (yaw and position) is fixed
  by that prior, as in the paper.
- **IMU**: the readings between frames ``k-1`` and ``k`` are preintegrated at the back end's
  current bias estimate of clone ``k-1``; the new clone's guess is that clone's estimate
  propagated through them (``pim.predict``); its bias guess is the previous bias. A
  ``CombinedImuFactor`` joins the two clones.
- **features** (:class:`fejgraph.frontend.mono_tracker.MonoFeatureTracker`, shared with the EuRoC front
  door): a feature waits until it has ``min_obs`` observations from active clones
  and a ray angle of at least ``min_parallax_deg`` between its first and last; it is then
  triangulated (linear DLT) from the back end's current clone estimates (the new clone at
  its prediction) and enters with all those observations. Gates, each counted:
  *depth*: the point lies at ``min_depth_m`` (1 m, DESIGN.md "VINS trial") to
  ``max_depth_m`` in every observing camera; *chi-square*: each observation's reprojection
  error, whitened by ``sqrt(sigma_px^2 + gate_extra_px^2)`` (the pixel noise plus an
  allowance for the estimate's own error), is below ``chi2.ppf(gate_prob, 2)``. A
  landmark's later observations pass the same two gates at the predicted pose.
- **window**: the back end keeps ``window`` clones after each marginalization and
  marginalizes the ``clones`` (N) oldest together when it holds ``window + N``, i.e. every
  N frames (:class:`WindowSchedule`), so every optimization spans ``window + 1 .. window + N``
  clones. ``window = 10`` (1 s at 10 Hz): on Gore a point stays in view 13 frames on
  average (median 10, 90th percentile 30), about the window's length, and it is the clone
  count of OpenVINS's defaults (11); longer windows cost more per step.
- **ended tracks** (``ended_tracks``, DROP and CKLAM only): a feature the newest frame does
  not observe has ended its track. ``"marginalize"``: when a leaving clone observes it, it
  leaves the state with the clone, marginalized with all its measurements (the prior reaches
  the clones that saw it, never a landmark); ``"remain"``: it stays while a remaining clone
  observes it and loses one measurement per marginalization, so with one clone no visual
  information ever reaches the prior (:mod:`fejgraph.policies`).
- landmarks the back end removes (marginalized by MARG or by KEEP's track end, or discarded
  as degenerate) are forgotten: the feature's next observation starts a new landmark.

Recorded per step (:class:`fejgraph.metrics.RunRecord`): the latest clone's pose and its 6x6
covariance (GTSAM's chart ``[rot, trans]``), and the back end's time for optimization plus
marginalization (no covariance recovery).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.stats import chi2

from custom_factors.imu import ImuKeys, combined_imu_factor, initial_prior_factors, predict
from fejgraph.metrics import RunRecord
from fejgraph.frontend.mono_tracker import MonoFeatureTracker, TrackerCounts
from fejgraph.policies import Policy, marginalize_clones, prune_weak_landmarks
from fejgraph.progress import frames as progress_frames
from fejgraph.covariance import recover_covariance
from fejgraph.observability import DIRECTIONS, ObservabilityMonitor
from fejgraph.engine import Smoother
from fejgraph.engine.blas import blas_limit
from fejgraph.validation import Choices
from fejgraph.variants import Variant
from fejgraph.backends.lm import optimize as optimize_core, study_lm_settings
from sims.montecarlo import RunAborted
from fejgraph.backends.measurements import MonoObs
from sims.vins import VinsDataset

DEFAULT_WINDOW = 10
#: What DROP and CKLAM do with a landmark whose track has ended (module docstring).
ENDED_TRACKS = Choices("ended_tracks", {
    "marginalize": "it leaves the state with the leaving clone that observes it, all its measurements marginalized",
    "remain": "it stays while a remaining clone observes it and loses the leaving clones' measurements",
}, default="marginalize")
DEFAULT_ENDED_TRACKS = ENDED_TRACKS.default


# ---------------------------------------------------------------------------- measurement records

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


def native_factors(m) -> list:
    """The GTSAM factors of an IMU or prior record (:class:`ImuObs`, :class:`StatePrior`,
    :class:`VelocityPrior`); ``TypeError`` for any other record."""
    if isinstance(m, (ImuObs, StatePrior, VelocityPrior)):
        return m.factors()
    raise TypeError(f"unknown measurement {type(m).__name__}")


@dataclass(frozen=True)
class VinsCamera:
    """Camera-IMU extrinsic and the normalized-coordinate noise ``(sigma_px / fx, sigma_px / fy)``."""

    T_body_cam: np.ndarray
    sigma_norm: np.ndarray

    @classmethod
    def from_dataset(cls, ds: VinsDataset) -> "VinsCamera":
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


# ---------------------------------------------------------------------------- our smoother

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
    (:class:`sims.vins_backends_gtsam.VinsFactorBuilder`: ``GenericProjectionFactorCal3_S2`` in normalized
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
        from sims.vins_backends_gtsam import VinsFactorBuilder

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
        from sims.vins_backends_gtsam import _new_values

        core = self.core
        graph = self.factors.graph(measurements)
        core.insert(_new_values(keys, guess, new_landmarks))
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


# ---------------------------------------------------------------------------- front end

@dataclass(frozen=True)
class VinsFrontEndParams:
    """Front-end settings (see the module docstring)."""

    min_obs: int = 3                 #: observations before a feature is triangulated
    min_parallax_deg: float = 1.0    #: ray angle between the first and last observation
    min_depth_m: float = 1.0         #: depth gate (every observing camera)
    max_depth_m: float = 40.0        #: triangulations farther than this are rejected
    gate_prob: float = 0.999         #: chi-square gate probability (2 dof)
    gate_extra_px: float = 3.0       #: allowance for the estimate's error, added in quadrature [px]


@dataclass
class FrontEndStats(TrackerCounts):
    """The tracker's counts and the vision measurements given to the back end."""

    measurements: int = 0


def run_vins(ds: VinsDataset, backend, fe: VinsFrontEndParams = VinsFrontEndParams()) -> RunRecord:
    """Run one back end over the whole dataset; return the latest clone's pose history with covariances."""
    cfg, init = ds.config, ds.init
    T_bc = cfg.T_imu_cam_matrix
    f = np.array([cfg.fx, cfg.fy])
    gate_sigma = np.sqrt(cfg.noise_px**2 + fe.gate_extra_px**2) / f
    gate = float(chi2.ppf(fe.gate_prob, 2))
    n = ds.num_frames
    T_est, P, step_ms = np.zeros((n, 4, 4)), np.zeros((n, 6, 6)), np.zeros(n)
    T_true = np.stack([ds.pose3(k).matrix() for k in range(n)])
    st = FrontEndStats()
    tracker = MonoFeatureTracker(min_obs=fe.min_obs, min_parallax_deg=fe.min_parallax_deg,
                                 min_depth_m=fe.min_depth_m, max_depth_m=fe.max_depth_m,
                                 gate_sigma=gate_sigma, gate_chi2=gate, counts=st)
    cam_est: dict[int, np.ndarray] = {}   # T_world_cam of active clones, refreshed each frame

    def record(k: int) -> RunRecord:
        return _vins_record(ds, T_true, T_est, P, step_ms, st, backend, k)

    for k in progress_frames(range(n)):
        keys = ImuKeys.at(k)
        if k == 0:
            pose, vel, bias = init.pose3(), np.asarray(init.v_world, float), init.bias()
            meas: list = [StatePrior(keys, pose, vel, bias, init.pose_sigmas(), init.sigma_vel, init.bias_sigmas())]
        else:
            prev = ImuKeys.at(k - 1)
            bias = backend.bias(prev.bias)
            pim = ds.preintegrate(k - 1, bias)
            pose, vel = predict(pim, backend.pose(prev.pose), backend.velocity(prev.vel), bias)
            meas = [ImuObs(prev, keys, pim)]
        cam_est = {i: backend.pose(ImuKeys.at(i).pose).matrix() @ T_bc for i in cam_est
                   if backend.is_active(ImuKeys.at(i).pose)}
        cam_est[k] = pose.matrix() @ T_bc
        frame = ds.frames[k]
        obs, new_lms = tracker.observe(k, cam_est, frame.feature_ids.tolist(), frame.z, backend.landmark)
        meas.extend(MonoObs(ImuKeys.at(i).pose, lk, z) for i, lk, z in obs)
        st.measurements += sum(isinstance(m, MonoObs) for m in meas)
        try:
            step_ms[k] = backend.step(k, keys, (pose, vel, bias), new_lms, meas)
            tracker.forget(backend.pop_removed())
            T_est[k] = backend.pose(keys.pose).matrix()
            P[k] = backend.covariance(keys.pose)
        except Exception as exc:
            raise RunAborted(k, n, float(ds.t_cam[k] - ds.t_cam[0]), exc, partial=record(k)) from exc
    return record(n)


def _vins_record(ds: VinsDataset, T_true, T_est, P, step_ms, st: FrontEndStats, backend, k: int) -> RunRecord:
    """The first ``k`` steps of a run as a :class:`RunRecord` (front-end and back-end counts as extras)."""
    extras = {name: np.array(v) for name, v in vars(st).items()}
    diag = getattr(backend, "diagnostics", None)
    if callable(diag):
        extras.update({f"backend_{name}": np.array(v) for name, v in diag().items()})
    return RunRecord(t=ds.t_cam[:k].copy(), T_true=T_true[:k], T_est=T_est[:k], P=P[:k], step_ms=step_ms[:k],
                     map_seed=ds.map_seed, noise_seed=ds.noise_seed, extras=extras)
