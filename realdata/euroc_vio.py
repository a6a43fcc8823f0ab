"""EuRoC VIO front door: from the replay CSV (:mod:`fejgraph.io.eqvio_csv`) to a running fixed-lag
smoother (any variant, any marginalization policy), as EuRoC variants of :mod:`.euroc_run`.

One clone per camera frame (20 Hz), keys ``X(k), V(k), B(k)``; the world frame is gravity-aligned
(GTSAM's ``MakeSharedU``: ``g = (0, 0, -9.81)``), its origin and yaw those of the first clone.

- **initialization from rest** (:func:`init_from_rest`): the sequence starts still, so over the
  first ``init_s`` = 1 s the mean specific force is ``f = R_wb^T (0, 0, g)``: with
  ``a = f / |f|``, ``roll = atan2(a_y, a_z)``, ``pitch = atan2(-a_x, sqrt(a_y^2 + a_z^2))``,
  ``yaw = 0``, ``R_wb = Ry(pitch) Rx(roll)``; gyro bias = mean gyro; accel bias
  ``b_a = f - R_wb^T (0, 0, g) = (|f| - g) a`` (the part along gravity, the only part separable
  from the tilt at rest; OpenVINS's static initializer does the same); position 0, velocity 0. Priors on clone 0 (:class:`EurocVioParams`): rotation 0.017 rad and position
  0.05 m (OpenVINS's, as the simulations; yaw and position are the gauge), velocity 0.01 m/s,
  accel bias 0.1 m/s^2 (its component along gravity is not separable from the tilt at rest;
  ADIS16448 biases are of this order), gyro bias 0.005 rad/s (the 1-s mean of a gyro shaken
  by the idling rotors, std ~0.08 rad/s, 200 samples, with margin). A mean specific force
  farther than ``rest_max_acc_dev`` (1 m/s^2) from ``g``, or fewer than 10 IMU samples in the
  window, raises :class:`VioInputError` (not at rest, or too short).
- **IMU**: readings as zero-order holds clipped to each frame interval (:func:`preintegrate`),
  ``CombinedImuFactor`` between consecutive clones, preintegrated at the back end's bias
  estimate of the older clone; the new clone's guess is that clone propagated (``pim.predict``).
  Noise densities (:func:`imu_noise`): ``imu_noise="eqf"`` (default, whenever the file has
  them): the file's ``eqf.input_var_{gyr,acc,gyr_bias_walk,acc_bias_walk}`` read as continuous
  variances (sigma = sqrt: 2.4e-4 rad/s/sqrt(Hz), 1.2e-2 m/s^2/sqrt(Hz), 1.3e-4, 4.5e-3 here), the
  values GTSAM's EqVIO example tuned for this sequence; ``"datasheet"``: EuRoC's ADIS16448
  values (gyro 1.6968e-4, accel 2.0e-3, bias walks 1.9393e-5, 3.0e-3).
- **features** (ids tracked by the file's front end; :class:`fejgraph.frontend.mono_tracker.MonoFeatureTracker`,
  shared with the VINS simulation): a feature waits until it has ``min_obs`` = 3
  observations from active clones and a ray angle of ``min_parallax_deg`` = 1 deg between its
  first and last; it is then triangulated by linear DLT from the back end's current clone
  estimates (the new clone at its prediction) and enters with all those observations, if every
  one passes the gates (else its track restarts). Camera noise: ``sigma_px`` = 1 px, i.e.
  ``(1 / fx, 1 / fy)`` in normalized units.
- **gates** on each later observation of a landmark, at the predicted pose and the landmark's
  current estimate: depth in ``[min_depth_m, max_depth_m]`` = [0.2, 40] m, and chi-square
  ``|(h - z) / s|^2 <= chi2.ppf(gate_prob, 2)`` (0.999: 13.8) with ``s = sqrt(sigma_px^2 +
  gate_extra_px^2) / f`` (3 px allowance for the prediction's own error; the values of the
  VINS simulation's front end). Rejections are counted; ``gated_fraction`` = rejected / tested.
- **standstill** (zero-velocity updates while the platform is still at rest): from clone 0 until the
  first frame whose median feature displacement from the previous frame (features in both)
  exceeds ``zupt_motion_px`` = 2 px, each clone gets a prior ``v = 0`` (sigma ``sigma_vel``);
  never again afterwards. Without it the 5 s of rest of V1_01 are pure dead reckoning (no
  parallax, no landmark): the 1-s gyro-bias mean is off by a few mrad/s and the position drifts
  ~0.25 m before take-off. At rest the pair disparity stays below 1 px (the rotors idling),
  in flight it is 0.3-30 px, so only the start is detected. ``zupt=False`` disables it.
- **window**: ``window`` = 10 clones kept, ``clones`` = 1 marginalized at a time (0.5 s at 20 Hz;
  ``options["window"]``, ``options["clones"]`` override).

Output: the latest clone's pose after each step (the online estimate) and its marginal covariance
(GTSAM's Pose3 chart), at the frame stamps. ``wall_s`` / ``cpu_s`` time the whole loop
(preintegration, front end and back end; loading and the covariance queries excluded).

The back end is one of :mod:`fejgraph.backends` (:func:`vio_backend`), fed its measurement records
(:mod:`fejgraph.backends.measurements`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Callable, Mapping

import gtsam
import numpy as np
from scipy.spatial.transform import Rotation

from custom_factors.imu import ImuKeys
from fejgraph.backends.factory import make_vins_backend
from fejgraph.backends.measurements import ImuObs, MonoObs, StatePrior, VelocityPrior
from fejgraph.backends.vins import VinsCamera, WindowSchedule
from fejgraph.errors import FejgraphError
from fejgraph.frontend.gating import chi2_threshold
from fejgraph.io.trajectory import Trajectory
from fejgraph.frontend.mono_tracker import MonoFeatureTracker, TrackerCounts
from fejgraph.progress import frames as progress_frames

__all__ = ["EurocVioParams", "VioInputError", "RestInit", "vio_backend", "VioRun", "init_from_rest", "imu_noise",
           "preintegration_params", "preintegrate", "run_vio", "register_euroc_vio_variants", "DATASHEET_NOISE"]

#: EuRoC's ADIS16448 densities: gyro [rad/s/sqrt(Hz)], accel [m/s^2/sqrt(Hz)], gyro / accel bias walks.
DATASHEET_NOISE = {"gyro": 1.6968e-4, "acc": 2.0e-3, "gyro_walk": 1.9393e-5, "acc_walk": 3.0e-3}
_EQF_NOISE = {"gyro": "eqf.input_var_gyr", "acc": "eqf.input_var_acc", "gyro_walk": "eqf.input_var_gyr_bias_walk",
              "acc_walk": "eqf.input_var_acc_bias_walk"}


class VioInputError(FejgraphError, ValueError):
    """The data cannot start the VIO (too short, not at rest, no frames after the IMU starts)."""


@dataclass(frozen=True)
class EurocVioParams:
    """Front-end settings (module docstring); :meth:`from_options` reads any of them from ``options``."""

    window: int = 10
    clones: int = 1
    init_s: float = 1.0
    rest_max_acc_dev: float = 1.0
    gravity: float = 9.81
    imu_noise: str = "eqf"
    sigma_px: float = 1.0
    min_obs: int = 3
    min_parallax_deg: float = 1.0
    min_depth_m: float = 0.2
    max_depth_m: float = 40.0
    gate_prob: float = 0.999
    gate_extra_px: float = 3.0
    sigma_rot: float = 0.017
    sigma_pos: float = 0.05
    sigma_vel: float = 0.01
    sigma_bias_acc: float = 0.1
    sigma_bias_gyro: float = 0.005
    zupt: bool = True
    zupt_motion_px: float = 2.0

    @classmethod
    def from_options(cls, options: Mapping | None) -> "EurocVioParams":
        names = {f.name: f.type for f in fields(cls)}
        kw = {k: v for k, v in (options or {}).items() if k in names and v is not None}
        return cls(**kw)


@dataclass(frozen=True)
class RestInit:
    """Initial state from the resting first second (module docstring)."""

    R_world_body: np.ndarray
    bias_gyro: np.ndarray
    bias_acc: np.ndarray
    acc_mean: np.ndarray
    roll: float
    pitch: float
    n_samples: int


def init_from_rest(imu, t0: float, init_s: float = 1.0, gravity: float = 9.81,
                   max_acc_dev: float = 1.0) -> RestInit:
    """Roll, pitch and gyro bias from the IMU samples in ``[t0, t0 + init_s]`` (the platform at rest)."""
    t = np.asarray(imu.t, float)
    m = (t >= t0) & (t <= t0 + init_s)
    n = int(m.sum())
    span = float(t[-1] - t[0]) if len(t) else 0.0
    if n < 10 or span < init_s:
        raise VioInputError(f"too short to initialize from rest: {n} IMU samples over {span:.3g} s, "
                            f"need {init_s:g} s (and at least 10 samples) of the platform at rest")
    a = np.asarray(imu.acc, float)[m].mean(axis=0)
    if not abs(np.linalg.norm(a) - gravity) <= max_acc_dev:
        raise VioInputError(f"not at rest over the first {init_s:g} s: mean specific force {np.linalg.norm(a):.3g} "
                            f"m/s^2, expected {gravity:g} +- {max_acc_dev:g}")
    u = a / np.linalg.norm(a)
    roll, pitch = float(np.arctan2(u[1], u[2])), float(np.arctan2(-u[0], np.hypot(u[1], u[2])))
    R = Rotation.from_euler("ZYX", [0.0, pitch, roll]).as_matrix()
    return RestInit(R, np.asarray(imu.gyro, float)[m].mean(axis=0), a - R.T @ np.array([0.0, 0.0, gravity]), a,
                    roll, pitch, n)


def imu_noise(dataset, which: str = "eqf") -> tuple[dict, str]:
    """Noise densities ``{gyro, acc, gyro_walk, acc_walk}`` and their source (``"eqf"`` or ``"datasheet"``).

    ``"eqf"`` falls back to the datasheet when the file lacks any of the four ``eqf.input_var_*``.
    """
    if which not in ("eqf", "datasheet"):
        raise ValueError(f"imu_noise must be 'eqf' or 'datasheet', got {which!r}")
    eqf = getattr(dataset, "eqf_params", {}) or {}
    if which == "eqf" and all(isinstance(eqf.get(k), float) and eqf[k] > 0 for k in _EQF_NOISE.values()):
        return {n: float(np.sqrt(eqf[k])) for n, k in _EQF_NOISE.items()}, "eqf"
    return dict(DATASHEET_NOISE), "datasheet"


def preintegration_params(noise: Mapping, gravity: float = 9.81) -> gtsam.PreintegrationCombinedParams:
    """``MakeSharedU(gravity)`` with the densities squared as covariances (integration sigma 1e-8)."""
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(gravity)
    I3 = np.eye(3)
    p.setGyroscopeCovariance(noise["gyro"] ** 2 * I3)
    p.setAccelerometerCovariance(noise["acc"] ** 2 * I3)
    p.setBiasOmegaCovariance(noise["gyro_walk"] ** 2 * I3)
    p.setBiasAccCovariance(noise["acc_walk"] ** 2 * I3)
    p.setIntegrationCovariance(1e-16 * I3)
    return p


def preintegrate(imu, a: float, b: float, params, bias) -> gtsam.PreintegratedCombinedMeasurements:
    """Readings over ``[a, b]`` as zero-order holds: sample ``i`` holds on ``[t_i, t_{i+1})`` clipped to
    ``[a, b]`` (the last sample holds on); at ``bias``."""
    t = imu.t
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    i = max(int(np.searchsorted(t, a, side="right")) - 1, 0)
    while i < len(t) and t[i] < b:
        dt = min(t[i + 1] if i + 1 < len(t) else b, b) - max(t[i], a)
        if dt > 0:
            pim.integrateMeasurement(imu.acc[i], imu.gyro[i], float(dt))
        i += 1
    return pim


def vio_backend(variant: str, policy, T_body_cam: np.ndarray, sigma_norm: np.ndarray, window: int, clones: int):
    """The VINS back end of ``variant`` (:func:`fejgraph.backends.make_vins_backend`): our smoother with
    ``policy`` for fej / standard / fixed, GTSAM's fixed-lag smoothers for lock-batch / lock-incremental,
    iSAM2 over the whole history for batch; ``window`` clones kept, ``clones`` marginalized together."""
    return make_vins_backend(variant, policy, VinsCamera(T_body_cam, sigma_norm), WindowSchedule(int(window), int(clones)))


@dataclass
class VioStats(TrackerCounts):
    """The tracker's counts, frames, vision measurements given to the back end, frames at rest (ZUPT)."""

    frames: int = 0
    measurements: int = 0
    standstill_frames: int = 0

    @property
    def gated_fraction(self) -> float:
        return (self.rejected_chi2 + self.rejected_depth) / self.tested if self.tested else 0.0


@dataclass
class VioRun:
    """The online estimates ``T (n,4,4)`` at stamps ``t``, timings, counts, the initial state and noise used."""

    t: np.ndarray
    T: np.ndarray
    step_ms: np.ndarray
    wall_s: float
    cpu_s: float
    stats: VioStats
    init: RestInit
    noise: dict
    noise_source: str
    backend: dict = field(default_factory=dict)
    P: np.ndarray | None = None        #: (n, 6, 6) the latest clone's pose covariance per frame (NaN where it failed)

    def trajectory(self) -> Trajectory:
        q = Rotation.from_matrix(self.T[:, :3, :3]).as_quat() if len(self.T) else np.zeros((0, 4))
        return Trajectory(self.t, self.T[:, :3, 3], q)


def _disparity_px(a, b, f: np.ndarray) -> float:
    """Median pixel displacement of the features in both frames ``a`` and ``b`` (``inf`` if none)."""
    _, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    if not len(ia):
        return float("inf")
    return float(np.median(np.linalg.norm((a.uv[ia] - b.uv[ib]) * f, axis=1)))


def run_vio(dataset, backend, params: EurocVioParams = EurocVioParams()) -> VioRun:
    """Run one back end over the dataset (module docstring); returns the latest clone's pose per frame."""
    fe = params
    imu = dataset.imu
    frames = [f for f in dataset.frames if f.t >= imu.t[0]]
    if len(frames) < 2:
        raise VioInputError(f"{len(frames)} camera frame(s) at or after the first IMU sample; need at least 2")
    init = init_from_rest(imu, frames[0].t, fe.init_s, fe.gravity, fe.rest_max_acc_dev)
    noise, source = imu_noise(dataset, fe.imu_noise)
    pparams = preintegration_params(noise, fe.gravity)
    T_bc = np.asarray(dataset.T_imu_cam, float)
    f = np.array([dataset.intrinsics.fx, dataset.intrinsics.fy])
    gate_sigma = np.hypot(fe.sigma_px, fe.gate_extra_px) / f
    gate = chi2_threshold(2, fe.gate_prob)
    n = len(frames)
    T_out, step_ms = np.zeros((n, 4, 4)), np.zeros(n)
    st = VioStats(frames=n)
    cam_est: dict[int, np.ndarray] = {}
    still = bool(fe.zupt)

    tracker = MonoFeatureTracker(min_obs=fe.min_obs, min_parallax_deg=fe.min_parallax_deg,
                                 min_depth_m=fe.min_depth_m, max_depth_m=fe.max_depth_m,
                                 gate_sigma=gate_sigma, gate_chi2=gate, counts=st)
    P_out = np.full((n, 6, 6), np.nan)
    cov_wall = cov_cpu = 0.0
    w0, c0 = time.perf_counter(), time.process_time()
    for k, fr in enumerate(progress_frames(frames)):
        keys = ImuKeys.at(k)
        if k == 0:
            pose = gtsam.Pose3(gtsam.Rot3(init.R_world_body), np.zeros(3))
            vel, bias = np.zeros(3), gtsam.imuBias.ConstantBias(init.bias_acc, init.bias_gyro)
            meas = [StatePrior(keys, pose, vel, bias, np.r_[np.full(3, fe.sigma_rot), np.full(3, fe.sigma_pos)],
                               fe.sigma_vel, np.r_[np.full(3, fe.sigma_bias_acc), np.full(3, fe.sigma_bias_gyro)])]
        else:
            prev = ImuKeys.at(k - 1)
            bias = backend.bias(prev.bias)
            pim = preintegrate(imu, frames[k - 1].t, fr.t, pparams, bias)
            nav = pim.predict(gtsam.NavState(backend.pose(prev.pose), backend.velocity(prev.vel)), bias)
            pose, vel = nav.pose(), np.asarray(nav.velocity(), float)
            meas = [ImuObs(prev, keys, pim)]
            if still and _disparity_px(frames[k - 1], fr, f) > fe.zupt_motion_px:
                still = False
        if still:
            meas.append(VelocityPrior(keys.vel, np.zeros(3), fe.sigma_vel))
            st.standstill_frames += 1
        cam_est = {i: backend.pose(ImuKeys.at(i).pose).matrix() @ T_bc for i in cam_est
                   if backend.is_active(ImuKeys.at(i).pose)}
        cam_est[k] = pose.matrix() @ T_bc
        obs, new_lms = tracker.observe(k, cam_est, fr.ids.tolist(), fr.uv, backend.landmark)
        meas.extend(MonoObs(ImuKeys.at(i).pose, lk, z) for i, lk, z in obs)
        st.measurements += sum(1 for m in meas if hasattr(m, "landmark_key"))
        step_ms[k] = backend.step(k, keys, (pose, vel, bias), new_lms, meas)
        tracker.forget(backend.pop_removed())
        T_out[k] = backend.pose(keys.pose).matrix()
        qw, qc = time.perf_counter(), time.process_time()
        try:
            P_out[k] = backend.covariance(keys.pose)
        except Exception:  # noqa: BLE001 - a covariance the back end cannot give: NaN, no NEES at that frame
            pass
        cov_wall, cov_cpu = cov_wall + time.perf_counter() - qw, cov_cpu + time.process_time() - qc
    wall, cpu = time.perf_counter() - w0 - cov_wall, time.process_time() - c0 - cov_cpu
    diag = getattr(backend, "diagnostics", None)
    return VioRun(np.array([fr.t for fr in frames]), T_out, step_ms, wall, cpu, st, init, noise, source,
                  dict(diag()) if callable(diag) else {}, P_out)


# ---------------------------------------------------------------------------- EuRoC variants
#: variant -> uses a marginalization policy
VIO_VARIANTS: dict[str, bool] = {"fej": True, "standard": True, "fixed": True, "lock-batch": False, "lock-incremental": False,
                                 "batch": False}


def _variant_fn(variant: str, make_backend: Callable = vio_backend):
    from realdata.euroc_run import VariantOutput

    def run(dataset, policy, options) -> VariantOutput:
        p = EurocVioParams.from_options(options)
        sigma = p.sigma_px / np.array([dataset.intrinsics.fx, dataset.intrinsics.fy])
        backend = make_backend(variant, policy, np.asarray(dataset.T_imu_cam, float), sigma, p.window, p.clones)
        r = run_vio(dataset, backend, p)
        s = r.stats
        diag = dict(r.backend)
        sp = diag.pop("spurious_information", None)
        monitor = None
        if sp is not None:      # the observability monitor (fejgraph.observability), per marginalization
            sp = np.asarray(sp, float)
            sp = sp[np.isfinite(sp)]
            monitor = {"marginalizations": int(len(sp)), "median": float(np.median(sp)) if len(sp) else None,
                       "max": float(sp.max()) if len(sp) else None}
        return VariantOutput(r.trajectory(), r.wall_s, r.cpu_s, gated_fraction=s.gated_fraction, covariances=r.P,
                             extras={
            "window": p.window, "clones": p.clones, "imu_noise": r.noise_source, "imu_densities": r.noise,
            "sigma_px": p.sigma_px, "step_ms_median": float(np.median(r.step_ms)),
            "step_ms_p95": float(np.percentile(r.step_ms, 95)),
            "init": {"roll_deg": float(np.degrees(r.init.roll)), "pitch_deg": float(np.degrees(r.init.pitch)),
                     "bias_gyro": r.init.bias_gyro.tolist(), "samples": r.init.n_samples},
            "front_end": {**vars(s), "gated_fraction": s.gated_fraction}, "backend": diag,
            "spurious_information": monitor})

    return run


def register_euroc_vio_variants(variants=tuple(VIO_VARIANTS), make_backend: Callable = vio_backend) -> None:
    """Register ``variants`` (of :data:`VIO_VARIANTS`) in :mod:`.euroc_run` on this front end, their back ends
    from ``make_backend`` (arguments of :func:`vio_backend`); idempotent. :mod:`.euroc_run` registers them
    all with :func:`vio_backend` when it is imported."""
    from realdata.euroc_run import register_euroc_variant

    for v in variants:
        register_euroc_variant(v, _variant_fn(v, make_backend), uses_policy=VIO_VARIANTS[v], replace=True)
