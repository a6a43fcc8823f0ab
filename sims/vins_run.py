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
from custom_factors.kernels import MonoProjection
from fejgraph.errors import FejgraphError, UnderconstrainedError
from fejgraph.metrics import RunRecord
from fejgraph.frontend.mono_tracker import MonoFeatureTracker, TrackerCounts
from fejgraph.policies import Policy, marginalize_clones, prune_weak_landmarks
from fejgraph.progress import frames as progress_frames
from fejgraph.covariance import recover_covariance
from fejgraph.observability import DIRECTIONS, ObservabilityMonitor
from fejgraph.engine import Smoother
from fejgraph.engine.blas import blas_limit
from fejgraph.policies_engine import marginalize_clones as marginalize_clones_engine
from fejgraph.policies_engine import prune_weak_landmarks as prune_weak_landmarks_engine
from fejgraph.smoother import SlidingWindowSmoother, SmootherParams
from fejgraph.validation import Choices
from fejgraph.variants import Variant
from sims.cores import optimize as optimize_core, study_lm_settings
from sims.montecarlo import RunAborted
from sims.measurements import MonoObs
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
    lm_retries: int = 0               #: engine core: optimizations repeated (on QR, then larger lambda: sims.cores.optimize)

    def count(self, res) -> None:
        """Add one policy marginalization (:class:`fejgraph.policies.PolicyMarginalization`)."""
        self.marginalizations += 1
        self.landmarks_marginalized += len(res.landmarks_marginalized)
        self.landmarks_discarded += len(res.landmarks_discarded)
        self.duplicates += len(res.duplicates)
        self.dropped_measurements += res.dropped_measurements
        self.fallbacks += int(res.fallback)


COVARIANCE_LANDMARK_RANK_RTOL = 1e-12  #: landmarks ignored by a failed covariance recovery: lambda_min < this * lambda_max


class _VinsWindowBackend:
    """What both VINS smoother back ends share: variant, policy, window schedule, counts, the landmarks
    they removed, the observability monitor, and the marginalization step of :meth:`step`."""

    def __init__(self, fej: bool, policy: Policy | str, schedule: WindowSchedule, variant, ended_tracks: str):
        self.variant = _backend_variant(fej, variant)
        self.policy = Policy.parse(policy)
        self.schedule = schedule
        self.ended_tracks = ENDED_TRACKS.check(ended_tracks)
        self.monitor = ObservabilityMonitor(DIRECTIONS["vins"])
        self.clones: list[ImuKeys] = []
        self.stats = BackendStats()
        self._removed: set[int] = set()

    def _marginalize_due(self, window, marginalize, prune, keys: ImuKeys) -> None:
        """Marginalize the schedule's oldest clones when it says so (``marginalize``: the policy function of
        the core), then discard the landmarks left under-constrained (``prune``)."""
        if self.schedule.due(len(self.clones)):
            n = self.schedule.clones
            res = marginalize(window, self.policy, [tuple(c) for c in self.clones[:n]],
                              tracking=_tracking(self.ended_tracks, keys))
            del self.clones[:n]
            self._removed.update(res.landmarks_removed)
            self.stats.count(res)
        weak = prune(window)
        self._removed.update(weak)
        self.stats.landmarks_pruned += len(weak)

    def pop_removed(self) -> set[int]:
        out, self._removed = self._removed, set()
        return out

    def diagnostics(self) -> dict:
        """Counts, and the observability monitor's injected information per marginalization
        (:class:`fejgraph.observability.ObservabilityMonitor`)."""
        return {**vars(self.stats), "spurious_information": self.monitor.series()}


class SmootherVinsBackend(_VinsWindowBackend):
    """Our :class:`SlidingWindowSmoother` (FEJ, STANDARD or FIXED) with a marginalization policy.

    ``fej`` picks FEJ (True) or STANDARD (False); ``variant`` (a :class:`~fejgraph.variants.Variant`
    or its name), when given, overrides it: FEJ, STANDARD or FIXED (the Markov blanket of every
    marginalization held at its value then, FE-VO). BATCH and GTSAM's smoothers are other back ends.

    Vision factors go through the batched :class:`MonoProjection` kernel; IMU and prior
    factors are native GTSAM factors, linearized by the smoother at the mixed point. Each step:
    insert, optimize, marginalize when the schedule says so
    (:func:`fejgraph.policies.marginalize_clones`), then discard any landmark left
    under-constrained (:func:`fejgraph.policies.prune_weak_landmarks`); all of it is timed.
    """

    def __init__(self, fej: bool, policy: Policy | str, camera: VinsCamera,
                 schedule: WindowSchedule = WindowSchedule(), params: SmootherParams = SmootherParams(),
                 variant: Variant | str | None = None, ended_tracks: str = DEFAULT_ENDED_TRACKS):
        super().__init__(fej, policy, schedule, variant, ended_tracks)
        self.smoother = SlidingWindowSmoother(self.variant, params)
        self.smoother.monitor = self.monitor
        self.vision = MonoProjection(np.asarray(camera.T_body_cam, float))
        self.sigma = np.asarray(camera.sigma_norm, float)

    def step(self, k: int, keys: ImuKeys, guess, new_landmarks: dict, measurements: list) -> float:
        sm = self.smoother
        pose, vel, bias = guess
        sm.insert(keys.pose, pose)
        sm.insert(keys.vel, np.asarray(vel, float))
        sm.insert(keys.bias, bias)
        for lk, p in new_landmarks.items():
            sm.insert(lk, np.asarray(p, float))
        vis = [m for m in measurements if isinstance(m, MonoObs)]
        for m in measurements:
            if not isinstance(m, MonoObs):
                for f in native_factors(m):
                    sm.add_native_factor(f)
        if vis:
            sm.add_factors(self.vision, np.array([[m.pose_key, m.landmark_key] for m in vis], np.int64),
                           {"z": np.stack([m.z for m in vis])}, self.sigma)
        self.clones.append(keys)
        t0 = time.perf_counter()
        self.stats.lm_iterations += sm.optimize().iterations
        self._marginalize_due(sm, marginalize_clones, prune_weak_landmarks, keys)
        return (time.perf_counter() - t0) * 1e3

    def is_active(self, key: int) -> bool:
        return self.smoother.exists(key)

    def pose(self, key: int) -> gtsam.Pose3:
        return self.smoother.estimate(key)

    def velocity(self, key: int) -> np.ndarray:
        return np.asarray(self.smoother.estimate(key), float)

    def bias(self, key: int) -> gtsam.imuBias.ConstantBias:
        return self.smoother.estimate(key)

    def landmark(self, key: int) -> np.ndarray:
        return np.asarray(self.smoother.estimate(key), float)

    def covariance(self, key: int) -> np.ndarray:
        """The smoother's marginal covariance; where its normal equations are numerically singular,
        :func:`covariance_by_elimination` (counted in ``stats.covariance_fallbacks``). Where that
        finds an under-constrained landmark, it is repeated on a copy without the landmarks whose
        vision information is numerically rank deficient (``lambda_min < 1e-12 lambda_max``; seen
        on Gore at 3 px in the final rest under DROP: one measurement left, eigenvalues 2.9 and
        2.7e16, i.e. the estimate within about 1e-6 m of the camera): a point seen once tells
        nothing about the poses. Counted in ``stats.covariance_landmarks_ignored``; the estimator keeps them."""
        try:
            return self.smoother.covariance(key)
        except UnderconstrainedError:
            self.stats.covariance_fallbacks += 1
        try:
            return covariance_by_elimination(self.smoother, key)
        except UnderconstrainedError:
            snap = self.smoother.snapshot()
            try:
                ignored = prune_weak_landmarks(self.smoother, rank_rtol=COVARIANCE_LANDMARK_RANK_RTOL)
                if not ignored:
                    raise
                C = covariance_by_elimination(self.smoother, key)
            finally:
                self.smoother.restore(snap)
            self.stats.covariance_landmarks_ignored += len(ignored)
            return C


class EngineVinsBackend(_VinsWindowBackend):
    """The estimator core :class:`fejgraph.engine.Smoother` (FEJ, STANDARD or FIXED) with a marginalization
    policy (:mod:`fejgraph.policies_engine`), on GTSAM's native factors
    (:class:`sims.vins_backends_gtsam.VinsFactorBuilder`: ``GenericProjectionFactorCal3_S2`` in normalized
    coordinates through the camera-IMU extrinsic, ``CombinedImuFactor``, priors). The same interface,
    schedule, timing and counts as :class:`SmootherVinsBackend`; the covariance is
    :func:`fejgraph.covariance.recover_covariance` (counted as there)."""

    def __init__(self, fej: bool, policy: Policy | str, camera: VinsCamera,
                 schedule: WindowSchedule = WindowSchedule(), params: SmootherParams = SmootherParams(),
                 variant: Variant | str | None = None, ended_tracks: str = DEFAULT_ENDED_TRACKS):
        from sims.vins_backends_gtsam import VinsFactorBuilder

        super().__init__(fej, policy, schedule, variant, ended_tracks)
        self.lm = study_lm_settings(params)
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
            self._marginalize_due(core, marginalize_clones_engine, prune_weak_landmarks_engine, keys)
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


def _tracking(ended_tracks: str, keys: ImuKeys):
    """The policy's ``tracking`` argument: the newest clone's pose when ended tracks leave the state."""
    return (keys.pose,) if ended_tracks == "marginalize" else None


def _backend_variant(fej: bool, variant) -> Variant:
    if variant is None:
        return Variant.FEJ if fej else Variant.STANDARD
    v = variant if isinstance(variant, Variant) else Variant.parse(variant)
    if v not in (Variant.FEJ, Variant.STANDARD, Variant.FIXED):
        raise ValueError(f"the VINS smoother back end runs fej, standard or fixed, not {v.value!r}")
    return v


def covariance_by_elimination(smoother: SlidingWindowSmoother, key: int) -> np.ndarray:
    """Marginal covariance of ``key`` from a square-root elimination of every other key.

    The smoother's :meth:`~SlidingWindowSmoother.covariance` factorizes the normal equations
    (Cholesky of the landmark-reduced ``J^T J``), which squares the condition number. Under DROP
    with one clone (= CKLAM) the marginal prior carries IMU information only, so the information on global position and
    yaw decays like dead reckoning (measured on Gore: 1.4e-8 m^-2 after 134 s, i.e. 8 km of
    sigma, beside 1e10 on the gyro-bias random walk): beyond ~1e16 the reduced normal equations
    are not positive definite in double precision although the problem is well posed. Here the
    other keys are eliminated by Householder QR (``smoother.marginalize``, as GTSAM eliminates
    a ``JacobianFactor``; conditioning not squared) on a snapshot that is restored afterwards:
    the resulting prior ``A_p`` on ``key`` is its square-root information, and the covariance is
    ``V diag(1 / s^2) V^T`` from the SVD ``A_p = U diag(s) V^T``. Same linearization (the mixed
    FEJ point) as the smoother's; about 0.1 s for a full window, so only a fallback.

    The rank test is :func:`fejgraph.prior.eliminate`'s, per column: on Gore at 3 px a window held
    rows of 4.5e9 beside a well-determined column of norm 22 with pivot 0.42 (smallest singular
    value of the eliminated block 0.21), which the former test on ``max|R|`` rejected.
    """
    snap = smoother.snapshot()
    try:
        smoother.marginalize([k for k in smoother.keys() if k != key])
        A = np.vstack([p.A for p in smoother.priors if p.keys == (key,)])
    finally:
        smoother.restore(snap)
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    if len(sv) < Vt.shape[1] or sv.min() <= 0:
        raise UnderconstrainedError(f"key {key} is unobserved (rank {len(sv)} of {Vt.shape[1]})", (key,))
    C = (Vt.T / sv**2) @ Vt
    return 0.5 * (C + C.T)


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
