"""Monocular VINS simulator on a :class:`~sims.trajectory.SplineTrajectory` (Chen et al. 2023, Sec. 4).

``build_vins_sim(trajectory, config, map_seed, noise_seed)`` gives a :class:`VinsDataset`:
camera frames at ``cam_rate_hz`` on the IMU grid, exact-increment IMU readings between
them (:mod:`sims.imu_synth`), monocular observations, and a perturbed initial state.

Features are made as OpenVINS's simulator makes them: at every frame, if fewer than
``min_features`` map points are visible, ``min_features - n_visible`` new points are
spawned at uniform random pixels with a uniform random depth (camera z) in
``depth_range_m``: ``p_cam = d [(u - cx)/fx, (v - cy)/fy, 1]``.  A point is visible when
``min_depth_m < z_cam <= max_depth_m`` (OpenVINS drops points beyond its generation
distance, 7 m; ``None`` disables the cap) and its true pixel lies in
``[0, width) x [0, height)``; it is then observed (no track-length cap; a point that
re-enters the view is seen again).  With the defaults about 115-130 points are seen per
frame (Gore, builtin); on Gore a point stays in view for 13 consecutive frames on average
(median 10, 90th percentile 30; run 0, 60 s, :mod:`sims.vins_drop_bookkeeping`).
Observations (:class:`sims.frames.FrameObservations`): pixels ``uv = uv_true + noise_px N(0, I)``,
measured as ``z = ((u - cx)/fx, (v - cy)/fy)`` (``z_true`` from ``uv_true``).

Seeds: the map seed alone drives spawning (visibility depends only on the truth), so
feature positions and ids do not depend on the noise seed; the noise seed drives the
IMU noise and bias walks, the pixel noise and the initial perturbation, each from its
own child stream (``SeedSequence(noise_seed, spawn_key=(1,)).spawn(3)``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from fejgraph.errors import TimestampError
from fejgraph.validation import check_numbers
from sims.imu_synth import ImuData, ImuNoise, imu_times, synthesize_imu
from sims.frames import FrameObservations
from sims.trajectory import SplineTrajectory

#: EuRoC MAV cam0 ``T_BS`` (camera to IMU body: ``R_CtoI``, ``p_CinI``), row-major 4x4, as in
#: OpenVINS's simulation configs.  The camera looks along body z (forward in the Gore file).
EUROC_T_IMU_CAM: tuple[float, ...] = (
    0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
    0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
    -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
    0.0, 0.0, 0.0, 1.0,
)


@dataclass(frozen=True)
class VinsSimConfig:
    """Simulation settings; defaults follow OpenVINS's simulator with EuRoC's camera."""

    imu_rate_hz: float = 400.0  # IMU rate; imu_rate_hz / cam_rate_hz must be an integer
    cam_rate_hz: float = 10.0  # camera rate
    width: int = 752  # [px] image width
    height: int = 480  # [px] image height
    fx: float = 458.654  # [px] EuRoC cam0 intrinsics (no distortion simulated)
    fy: float = 457.296
    cx: float = 367.215
    cy: float = 248.375
    T_imu_cam: tuple[float, ...] = EUROC_T_IMU_CAM  # row-major 4x4 camera-to-IMU pose
    noise_px: float = 1.0  # [px] pixel noise sigma per axis
    min_features: int = 100  # top up to this many visible points per frame (OpenVINS num_pts)
    depth_range_m: tuple[float, float] = (5.0, 7.0)  # [m] depth of spawned points
    min_depth_m: float = 0.2  # [m] visibility: camera z above this
    max_depth_m: float | None = 7.0  # [m] visibility: camera z at most this (OpenVINS sim_max_feature_gen_distance)
    max_features_per_frame: int | None = None  # keep at most this many (lowest ids, i.e. oldest); None: all
    imu_noise: ImuNoise = field(default_factory=ImuNoise)  # OpenVINS IMU noise densities
    gravity: float = 9.81  # [m/s^2], world gravity (0, 0, -g) as MakeSharedU
    bias_gyro0: tuple[float, float, float] = (0.0, 0.0, 0.0)  # true gyro bias at the start
    bias_acc0: tuple[float, float, float] = (0.0, 0.0, 0.0)  # true accel bias at the start
    init_sigma_rot: float = 0.017  # [rad] initial perturbation = prior sigma (OpenVINS)
    init_sigma_pos: float = 0.05  # [m]
    init_sigma_vel: float = 0.01  # [m/s]
    init_sigma_bias_gyro: float = 0.02  # [rad/s] (OpenVINS's 0.02 for the remaining IMU states)
    init_sigma_bias_acc: float = 0.02  # [m/s^2]
    start_s: float = 0.0  # [s] first frame at trajectory.start + start_s
    duration_s: float | None = None  # [s] None: as long as the trajectory allows

    def __post_init__(self):
        check_numbers(self, positive=("imu_rate_hz", "cam_rate_hz", "width", "height", "fx", "fy", "noise_px",
                                      "min_features", "depth_range_m", "min_depth_m", "max_depth_m",
                                      "max_features_per_frame", "duration_s"),
                      non_negative=("cx", "cy", "gravity", "init_sigma_rot", "init_sigma_pos", "init_sigma_vel",
                                    "init_sigma_bias_gyro", "init_sigma_bias_acc", "start_s"))

    @property
    def T_imu_cam_matrix(self) -> np.ndarray:
        return np.asarray(self.T_imu_cam, float).reshape(4, 4)

    def calibration(self) -> gtsam.Cal3_S2:
        return gtsam.Cal3_S2(self.fx, self.fy, 0.0, self.cx, self.cy)


@dataclass(frozen=True)
class InitialState:
    """Truth perturbed once by the prior sigmas, with those sigmas.

    Pose: ``T_est = T_true Exp(xi)``, ``xi ~ N(0, diag(rot^2 I3, pos^2 I3))`` in GTSAM's
    Pose3 chart, so a ``PriorFactorPose3(T_est, sigmas)`` is exactly consistent.
    Velocity and biases: additive Gaussian (velocity in the world frame).
    """

    R_world_body: np.ndarray
    p_world: np.ndarray
    v_world: np.ndarray
    bias_gyro: np.ndarray
    bias_acc: np.ndarray
    sigma_rot: float
    sigma_pos: float
    sigma_vel: float
    sigma_bias_gyro: float
    sigma_bias_acc: float

    def pose3(self) -> gtsam.Pose3:
        return gtsam.Pose3(gtsam.Rot3(self.R_world_body), self.p_world)

    def bias(self) -> gtsam.imuBias.ConstantBias:
        return gtsam.imuBias.ConstantBias(self.bias_acc, self.bias_gyro)

    def pose_sigmas(self) -> np.ndarray:
        """``[rot x3, trans x3]`` (GTSAM Pose3 order)."""
        return np.r_[np.full(3, self.sigma_rot), np.full(3, self.sigma_pos)]

    def bias_sigmas(self) -> np.ndarray:
        """``[acc x3, gyro x3]`` (GTSAM ``ConstantBias`` order)."""
        return np.r_[np.full(3, self.sigma_bias_acc), np.full(3, self.sigma_bias_gyro)]


@dataclass(frozen=True)
class VinsDataset:
    """A seeded VINS run: truth at camera times, IMU stream, observations, initial state.

    IMU readings ``imu_index[k] .. imu_index[k+1]-1`` lie between frames ``k`` and ``k+1``
    (see :meth:`preintegrate`); ``t_cam[k] == imu.t[imu_index[k]]``.  The stream holds one
    reading past the last frame, so the true bias at each frame is ``imu.bias_*[imu_index]``.
    """

    config: VinsSimConfig
    map_seed: int
    noise_seed: int
    t_cam: np.ndarray  # (K,) [s]
    R_world_body: np.ndarray  # (K, 3, 3) true IMU orientation
    p_world: np.ndarray  # (K, 3) true IMU position
    v_world: np.ndarray  # (K, 3) true IMU velocity
    bias_gyro: np.ndarray  # (K, 3) true gyro bias
    bias_acc: np.ndarray  # (K, 3) true accel bias
    imu: ImuData  # noisy readings
    imu_index: np.ndarray  # (K,) int
    frames: tuple[FrameObservations, ...]  # (K,)
    features_world: np.ndarray  # (F, 3) true points; feature id = row
    feature_spawn_frame: np.ndarray  # (F,) frame that spawned each point
    init: InitialState

    @property
    def num_frames(self) -> int:
        return int(self.t_cam.size)

    def pose3(self, k: int) -> gtsam.Pose3:
        """True ``T_world_body`` at frame ``k``."""
        return gtsam.Pose3(gtsam.Rot3(self.R_world_body[k]), self.p_world[k])

    def navstate(self, k: int) -> gtsam.NavState:
        return gtsam.NavState(gtsam.Rot3(self.R_world_body[k]), self.p_world[k], self.v_world[k])

    def bias(self, k: int) -> gtsam.imuBias.ConstantBias:
        return gtsam.imuBias.ConstantBias(self.bias_acc[k], self.bias_gyro[k])

    def body_P_cam(self) -> gtsam.Pose3:
        return gtsam.Pose3(self.config.T_imu_cam_matrix)

    def preintegration_params(self) -> gtsam.PreintegrationCombinedParams:
        return self.config.imu_noise.preintegration_params(self.config.gravity)

    def preintegrate(self, k: int, bias: gtsam.imuBias.ConstantBias | None = None,
                     params: gtsam.PreintegrationCombinedParams | None = None
                     ) -> gtsam.PreintegratedCombinedMeasurements:
        """Readings from frame ``k`` to ``k+1`` preintegrated at ``bias`` (default zero)."""
        pim = gtsam.PreintegratedCombinedMeasurements(
            self.preintegration_params() if params is None else params,
            gtsam.imuBias.ConstantBias() if bias is None else bias)
        return self.imu.integrate(pim, int(self.imu_index[k]), int(self.imu_index[k + 1]))


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def build_vins_sim(trajectory: SplineTrajectory, config: VinsSimConfig = VinsSimConfig(),
                   map_seed: int = 0, noise_seed: int = 0) -> VinsDataset:
    """Simulate frames, IMU, features and the initial state (see the module docstring)."""
    c = config
    spf = c.imu_rate_hz / c.cam_rate_hz
    if abs(spf - round(spf)) > 1e-9 or spf < 1:
        raise ValueError(f"imu_rate_hz / cam_rate_hz = {spf} must be a positive integer")
    spf = int(round(spf))
    t0 = trajectory.start + c.start_s
    room = trajectory.end - t0 - 1.0 / c.imu_rate_hz  # one reading past the last frame
    dur = room if c.duration_s is None else float(c.duration_s)
    if dur > room + 1e-9 or dur < 0:
        raise TimestampError(f"duration {dur} s from t={t0} exceeds the trajectory (ends {trajectory.end})")
    K = int(np.floor(dur * c.cam_rate_hz + 1e-9)) + 1
    times = imu_times(t0, (K - 1) * spf + 1, c.imu_rate_hz)

    rng_map = np.random.default_rng(np.random.SeedSequence(map_seed, spawn_key=(0,)))
    ss_imu, ss_px, ss_init = np.random.SeedSequence(noise_seed, spawn_key=(1,)).spawn(3)
    imu = synthesize_imu(trajectory, times, gravity=c.gravity, noise=c.imu_noise,
                         rng=np.random.default_rng(ss_imu), bias_gyro0=c.bias_gyro0, bias_acc0=c.bias_acc0)
    idx = np.arange(K) * spf
    t_cam = times[idx]
    R_wb, p_wb = trajectory.pose(t_cam)
    v_wb = trajectory.velocity(t_cam)
    T_bc = c.T_imu_cam_matrix
    R_wc = R_wb @ T_bc[:3, :3]
    p_wc = p_wb + R_wb @ T_bc[:3, 3]

    rng_px = np.random.default_rng(ss_px)
    feats = np.empty((0, 3))
    spawn = np.empty(0, np.int64)
    frames = []
    for k in range(K):
        p_c = (feats - p_wc[k]) @ R_wc[k]  # R_wc^T (f - p_wc), row-wise
        z = p_c[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = c.fx * p_c[:, 0] / z + c.cx
            v = c.fy * p_c[:, 1] / z + c.cy
        vis = (z > c.min_depth_m) & (u >= 0) & (u < c.width) & (v >= 0) & (v < c.height)
        if c.max_depth_m is not None:
            vis &= z <= c.max_depth_m
        ids = np.flatnonzero(vis)
        if c.max_features_per_frame is not None:
            ids = ids[:c.max_features_per_frame]
        uv = np.stack([u[ids], v[ids]], -1)
        n_new = c.min_features - ids.size
        if n_new > 0:
            uv_new = rng_map.uniform((0.0, 0.0), (c.width, c.height), size=(n_new, 2))
            d = rng_map.uniform(*c.depth_range_m, size=n_new)
            pc = d[:, None] * np.stack([(uv_new[:, 0] - c.cx) / c.fx, (uv_new[:, 1] - c.cy) / c.fy,
                                        np.ones(n_new)], -1)
            new_ids = feats.shape[0] + np.arange(n_new)
            feats = np.vstack([feats, pc @ R_wc[k].T + p_wc[k]])
            spawn = np.r_[spawn, np.full(n_new, k)]
            ids, uv = np.r_[ids, new_ids], np.vstack([uv, uv_new])
        uv_noisy = uv + c.noise_px * rng_px.standard_normal(uv.shape)
        norm = np.stack([(uv_noisy[:, 0] - c.cx) / c.fx, (uv_noisy[:, 1] - c.cy) / c.fy], -1)
        norm_true = np.stack([(uv[:, 0] - c.cx) / c.fx, (uv[:, 1] - c.cy) / c.fy], -1)
        frames.append(FrameObservations(feature_ids=_frozen(ids.astype(np.int64)), z=_frozen(norm),
                                        z_true=_frozen(norm_true)))

    rng_init = np.random.default_rng(ss_init)
    xi = rng_init.standard_normal(6) * np.r_[np.full(3, c.init_sigma_rot), np.full(3, c.init_sigma_pos)]
    T0 = gtsam.Pose3(gtsam.Rot3(R_wb[0]), p_wb[0]).compose(gtsam.Pose3.Expmap(xi))
    init = InitialState(
        R_world_body=_frozen(T0.rotation().matrix()), p_world=_frozen(np.asarray(T0.translation())),
        v_world=_frozen(v_wb[0] + c.init_sigma_vel * rng_init.standard_normal(3)),
        bias_gyro=_frozen(imu.bias_gyro[0] + c.init_sigma_bias_gyro * rng_init.standard_normal(3)),
        bias_acc=_frozen(imu.bias_acc[0] + c.init_sigma_bias_acc * rng_init.standard_normal(3)),
        sigma_rot=c.init_sigma_rot, sigma_pos=c.init_sigma_pos, sigma_vel=c.init_sigma_vel,
        sigma_bias_gyro=c.init_sigma_bias_gyro, sigma_bias_acc=c.init_sigma_bias_acc)
    imu = ImuData(**{f: _frozen(getattr(imu, f)) for f in ("t", "dt", "gyro", "acc", "bias_gyro", "bias_acc")})
    return VinsDataset(
        config=c, map_seed=int(map_seed), noise_seed=int(noise_seed), t_cam=_frozen(t_cam),
        R_world_body=_frozen(R_wb), p_world=_frozen(p_wb), v_world=_frozen(v_wb),
        bias_gyro=_frozen(imu.bias_gyro[idx]), bias_acc=_frozen(imu.bias_acc[idx]),
        imu=imu, imu_index=_frozen(idx), frames=tuple(frames), features_world=_frozen(feats),
        feature_spawn_frame=_frozen(spawn), init=init)
