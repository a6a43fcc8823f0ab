"""VO simulation driver: a front end shared by every back end, and our smoother as a back end.

Front end (the same for all variants, so all see the same measurements):
- frame 0 starts at the true pose with a tight gauge prior (sigma 1e-3 rad / 1e-3 m);
  monocular VO also gets a scale constraint, the true distance between the first two
  positions (sigma 1e-3 m) — the papers fix gauge and scale by a prior.
- frame 1 is predicted from frame 0's estimate with the true relative motion perturbed by
  noise (0.01 rad, 0.05 m: a noisy odometry guess); later frames by constant velocity
  ``T_k = T_{k-1} T_{k-2}^-1 T_{k-1}`` from the back end's estimates. Never the truth itself.
- stereo landmarks are initialized by back-projecting their first measurement from the
  predicted pose; measurements with disparity below ``min_disparity_px`` are rejected and counted.
- an observation of an existing landmark whose current estimate lies behind the predicted
  camera (depth below ``min_depth_m``) is rejected and counted (a front-end gate, as a real
  tracker would drop it); the smoother itself raises on such input.
- monocular landmarks wait until ``mono_min_obs`` observations with a parallax of at least
  ``mono_min_parallax_deg``, then are triangulated (linear DLT) from the back end's pose
  estimates and added together with all their observations so far.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from custom_factors.kernels import MonoProjection, PoseDistance, PosePrior, StereoProjection
from fejgraph.errors import FejgraphError
from fejgraph.metrics import RunRecord
from fejgraph.policies import keep_marginalize
from fejgraph.smoother import SlidingWindowSmoother, SmootherParams
from fejgraph.variants import Variant
from sims.measurements import CameraModel, DistanceObs, MonoObs, PosePrior as PosePriorObs, StereoObs
from sims.vo_room import VoDataset, backproject_stereo

GAUGE_SIGMAS = np.array([1e-3] * 3 + [1e-3] * 3)


@dataclass(frozen=True)
class FrontEndParams:
    """Front-end settings (see the module docstring)."""

    min_disparity_px: float = 1.0        #: stereo measurements below are rejected
    mono_min_obs: int = 3                #: observations before a mono landmark is triangulated
    mono_min_parallax_deg: float = 1.5   #: minimum ray angle for mono triangulation
    mono_bootstrap_frames: int = 2       #: frames 1..this accept 2 observations and 0.5 deg (start-up)
    max_depth_m: float = 60.0            #: triangulations farther than this are rejected
    min_depth_m: float = 0.1             #: observations of landmarks closer/behind the predicted camera are rejected
    init_rot_sigma: float = 0.005        #: noise of the frame-1 relative-motion guess [rad]
    init_trans_sigma: float = 0.01       #: [m] (5 % of the 0.2 m frame-to-frame baseline)
    scale_sigma_m: float = 1e-3          #: mono scale constraint


@dataclass
class FrontEndStats:
    rejected_disparity: int = 0
    rejected_triangulation: int = 0
    rejected_depth: int = 0
    landmarks: int = 0
    measurements: int = 0


class SmootherVoBackend:
    """Our :class:`SlidingWindowSmoother` (FEJ / STANDARD / FIXED / BATCH) with the KEEP policy."""

    def __init__(self, variant: Variant, camera: CameraModel, mono: bool, window: int | None = 40,
                 params: SmootherParams = SmootherParams()):
        self.variant = variant
        self.window = None if variant is Variant.BATCH else window
        self.smoother = SlidingWindowSmoother(variant, params)
        self.mono = mono
        self.sigma = camera.sigma_px / camera.fx if mono else camera.sigma_px
        self.vision = MonoProjection() if mono else StereoProjection(camera.fx, camera.fy, camera.cx, camera.cy, camera.baseline)
        self.prior_kernel, self.dist_kernel = PosePrior(), PoseDistance()
        self.poses: list[int] = []

    def step(self, k, pose_key, pose_guess, new_landmarks, measurements) -> float:
        sm = self.smoother
        sm.insert(pose_key, pose_guess)
        self.poses.append(pose_key)
        for key, p in new_landmarks.items():
            sm.insert(key, p)
        vis = [m for m in measurements if isinstance(m, (StereoObs, MonoObs))]
        if vis:
            keys = np.array([[m.pose_key, m.landmark_key] for m in vis], np.int64)
            z = np.stack([m.z for m in vis])
            sm.add_factors(self.vision, keys, {"z": z}, self.sigma)
        for m in measurements:
            if isinstance(m, PosePriorObs):
                sm.add_factors(self.prior_kernel, [[m.key]], {"T": m.pose.matrix()[None]}, m.sigmas)
            elif isinstance(m, DistanceObs):
                sm.add_factors(self.dist_kernel, [[m.key1, m.key2]], {"d": np.array([m.distance])}, m.sigma)
        t0 = time.perf_counter()
        sm.optimize()
        if self.window is not None and len(self.poses) > self.window:
            keep_marginalize(sm, [self.poses.pop(0)])
        return (time.perf_counter() - t0) * 1e3

    def pose(self, key):
        return self.smoother.estimate(key)

    def point(self, key):
        return np.asarray(self.smoother.estimate(key))

    def covariance(self, key):
        return self.smoother.covariance(key)


def _triangulate(Ts: list[np.ndarray], zs: list[np.ndarray]) -> np.ndarray:
    """Linear DLT from normalized observations: rows ``x P3 - P1``, ``y P3 - P2`` with ``P = [R^T | -R^T t]``."""
    rows = []
    for T, z in zip(Ts, zs):
        Rt = T[:3, :3].T
        P = np.hstack([Rt, (-Rt @ T[:3, 3])[:, None]])
        rows.append(z[0] * P[2] - P[0])
        rows.append(z[1] * P[2] - P[1])
    _, _, Vt = np.linalg.svd(np.asarray(rows))
    h = Vt[-1]
    return h[:3] / h[3]


def _ray_angle_deg(Ts, zs) -> float:
    d = [T[:3, :3] @ np.array([z[0], z[1], 1.0]) for T, z in zip(Ts, zs)]
    d = [v / np.linalg.norm(v) for v in d]
    return float(np.degrees(np.arccos(np.clip(np.dot(d[0], d[-1]), -1, 1))))


def run_vo(dataset: VoDataset, backend, fe: FrontEndParams = FrontEndParams(), seed: int | None = None) -> RunRecord:
    """Run one back end over the whole dataset; return the latest-pose history with covariances."""
    cfg = dataset.config
    mono = cfg.camera == "mono"
    cam = dataset.camera_model
    rng = np.random.default_rng([2, dataset.noise_seed if seed is None else seed])
    n = dataset.n_frames
    T_est, P, step_ms = np.zeros((n, 4, 4)), np.zeros((n, 6, 6)), np.zeros(n)
    stats = FrontEndStats()
    created: set[int] = set()
    abandoned: set[int] = set()
    pending: dict[int, list[tuple[int, np.ndarray]]] = {}
    est: list[np.ndarray] = []
    for k in range(n):
        frame = dataset.frames[k]
        meas = []
        if k == 0:
            guess = gtsam.Pose3(dataset.T_world_cam[0])
            meas.append(PosePriorObs(X(0), guess, GAUGE_SIGMAS))
        elif k == 1:
            rel = np.linalg.inv(dataset.T_world_cam[0]) @ dataset.T_world_cam[1]
            noise = np.concatenate([rng.normal(0, fe.init_rot_sigma, 3), rng.normal(0, fe.init_trans_sigma, 3)])
            guess = gtsam.Pose3(est[0]).compose(gtsam.Pose3(rel)).retract(noise)
            if mono:
                d = float(np.linalg.norm(dataset.T_world_cam[1][:3, 3] - dataset.T_world_cam[0][:3, 3]))
                meas.append(DistanceObs(X(0), X(1), d, fe.scale_sigma_m))
        else:
            T1, T2 = est[k - 1], est[k - 2]
            guess = gtsam.Pose3(T1 @ np.linalg.inv(T2) @ T1)
        G = guess.matrix()
        new_lms: dict[int, np.ndarray] = {}
        for tid, z in zip(frame.track_ids, frame.z):
            tid = int(tid)
            key = L(tid)
            if tid in abandoned:
                continue
            if tid in created:
                try:
                    p_c = G[:3, :3].T @ (backend.point(key) - G[:3, 3])
                except FejgraphError:  # the landmark left the window (all its observers marginalized)
                    abandoned.add(tid)
                    continue
                if p_c[2] < fe.min_depth_m:
                    stats.rejected_depth += 1
                    continue
                meas.append(MonoObs(X(k), key, z) if mono else StereoObs(X(k), key, z))
                continue
            if not mono:
                if z[0] - z[1] < fe.min_disparity_px:
                    stats.rejected_disparity += 1
                    continue
                p_c = backproject_stereo(z, cam)
                new_lms[key] = G[:3, :3] @ p_c + G[:3, 3]
                created.add(tid)
                meas.append(StereoObs(X(k), key, z))
                continue
            obs = pending.setdefault(tid, [])
            obs.append((k, z))
            boot = k <= fe.mono_bootstrap_frames
            if len(obs) < (2 if boot else fe.mono_min_obs):
                continue
            Ts = [est[i] if i < k else G for i, _ in obs]
            zs = [o[1] for o in obs]
            if _ray_angle_deg(Ts, zs) < (0.5 if boot else fe.mono_min_parallax_deg):
                continue
            p = _triangulate(Ts, zs)
            depths = [(T[:3, :3].T @ (p - T[:3, 3]))[2] for T in Ts]
            if min(depths) < 0.2 or max(depths) > fe.max_depth_m or not np.all(np.isfinite(p)):
                stats.rejected_triangulation += 1
                pending.pop(tid)
                abandoned.add(tid)  # give the track up
                continue
            new_lms[key] = p
            created.add(tid)
            pending.pop(tid)
            meas.extend(MonoObs(X(i), key, zz) for i, zz in obs)
        stats.landmarks += len(new_lms)
        stats.measurements += sum(isinstance(m, (MonoObs, StereoObs)) for m in meas)
        step_ms[k] = backend.step(k, X(k), guess, new_lms, meas)
        T_est[k] = backend.pose(X(k)).matrix()
        P[k] = backend.covariance(X(k))
        est.append(T_est[k])
    return RunRecord(t=dataset.times.copy(), T_true=dataset.T_world_cam.copy(), T_est=T_est, P=P, step_ms=step_ms,
                     map_seed=dataset.map_seed, noise_seed=dataset.noise_seed,
                     extras={"rejected_disparity": np.array(stats.rejected_disparity),
                             "rejected_triangulation": np.array(stats.rejected_triangulation),
                             "rejected_depth": np.array(stats.rejected_depth),
                             "landmarks": np.array(stats.landmarks), "measurements": np.array(stats.measurements)})
