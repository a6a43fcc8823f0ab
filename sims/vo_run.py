"""VO simulation driver: a front end shared by every back end (:mod:`fejgraph.backends`).

Front end (the same for all variants, so all see the same measurements):
- frame 0 starts at the true pose with a tight gauge prior (sigma 1e-3 rad / 1e-3 m);
  monocular VO also fixes scale: by default (``mono_scale="second-pose"``) with the same prior
  on frame 1's true pose (the first two poses known: DESIGN.md allows "a scale constraint, e.g.
  on the distance or position of the second pose"; this full-pose prior also fixes frame 1's
  rotation, exact information at the truth, so it does not bias consistency). The alternative ``"distance"``
  (the true distance between the first two positions, sigma 1e-3 m) leaves the direction of
  the first 0.2 m baseline to the images; with the room's far features (8-20 m, parallax
  0.6-1.4 deg against 0.11 deg noise) that direction is nearly ambiguous with a rotation, the
  bootstrap picks a wrong one (measured: frame 1 moved 0.2 m *up* instead of sideways with the
  inward camera) and the map collapses or runs to infinity within seconds.
- frame 1 is predicted from frame 0's estimate with the true relative motion perturbed by
  noise (0.01 rad, 0.05 m: a noisy odometry guess); later frames by constant velocity
  ``T_k = T_{k-1} T_{k-2}^-1 T_{k-1}`` from the back end's estimates. Never the truth itself.
- stereo landmarks are initialized by back-projecting their first measurement from the
  predicted pose; measurements with disparity below ``min_disparity_px`` are rejected and counted.
- an observation of an existing landmark whose current estimate lies behind the predicted
  camera (depth below ``min_depth_m``) is rejected and counted (a front-end gate, as a real
  tracker would drop it); the smoother itself raises on such input.
- monocular landmarks wait until ``mono_min_obs`` observations with a parallax of at least
  ``mono_min_parallax_deg``, then are triangulated (linear DLT, :func:`triangulate`) from the
  back end's pose estimates and added together with all their observations so far.
- stereo observations of existing landmarks with a disparity ``uL - uR <= 0`` are rejected and
  counted (``rejected_disparity``); the smoother raises on them.
- optional outlier gate (``gate_prob``, off by default; :mod:`fejgraph.frontend.gating`): the observations
  of existing landmarks in a frame are tested together, ``e^T S^-1 e <= chi2.ppf(gate_prob, m)``
  at the predicted pose refined against them (pose-only Huber Gauss-Newton, landmarks held), with
  ``S = R + H_p P_p H_p^T`` and ``P_p`` the back end's ``landmark_covariances`` (conditional on
  the poses). Rejections are counted in ``rejected_gate``. A back end without
  ``landmark_covariances`` gates with ``P_p = 0`` (stricter). With the gate on, a stereo landmark
  starts only when a second view agrees with its first (the point back-projected from the first
  view, with that view's covariance, is gated with the others; both measurements then enter), so
  a single outlier cannot start a landmark; when they disagree the track restarts from the newer
  view. Monocular landmarks are triangulated as before (their later views are gated).
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from custom_factors.kernels import MonoProjection, StereoProjection
from fejgraph.backends.measurements import CameraModel, DistanceObs, MonoObs, PosePrior as PosePriorObs, StereoObs
from fejgraph.errors import FejgraphError, TriangulationError
from fejgraph.frontend.gating import gate_observations
from fejgraph.frontend.triangulation import ray_angle_deg as _ray_angle_deg, triangulate_dlt as _triangulate
from fejgraph.metrics import RunRecord
from fejgraph.nullspace import GAUGE_SIGMAS
from fejgraph.progress import frames as progress_frames
from sims.montecarlo import RunAborted
from sims.vo_room import VoDataset, backproject_stereo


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
    mono_scale: str = "second-pose"      #: mono gauge+scale: "second-pose" prior, or "distance" x0-x1 only
    scale_sigma_m: float = 1e-3          #: sigma of the "distance" constraint
    gate_prob: float | None = None       #: chi-square gate level on observations of known landmarks (None: off)

    def __post_init__(self):
        if self.mono_scale not in ("second-pose", "distance"):
            raise ValueError(f"FrontEndParams.mono_scale must be 'second-pose' or 'distance', got {self.mono_scale!r}")


@dataclass
class FrontEndStats:
    rejected_disparity: int = 0
    rejected_triangulation: int = 0
    rejected_depth: int = 0
    rejected_gate: int = 0
    landmarks: int = 0
    measurements: int = 0


def triangulate(Ts: list[np.ndarray], zs: list[np.ndarray], min_parallax_deg: float = 0.0, min_depth_m: float = 0.0,
                max_depth_m: float = np.inf, key: int | None = None) -> np.ndarray:
    """DLT triangulation (:func:`_triangulate`) of normalized observations ``zs`` from camera poses ``Ts``.

    Raises :class:`~fejgraph.errors.TriangulationError` naming the landmark ``key`` when the ray
    angle is below ``min_parallax_deg``, the point is not finite, or a depth falls outside
    ``[min_depth_m, max_depth_m]`` (behind a camera, or too far).
    """
    from fejgraph.errors import key_name

    who = "feature" if key is None else f"landmark {key_name(key)}"
    if len(Ts) < 2:
        raise TriangulationError(f"{who}: {len(Ts)} observation(s), triangulation needs two")
    ang = _ray_angle_deg(Ts, zs)
    if not ang >= min_parallax_deg:
        raise TriangulationError(f"{who}: parallax {ang:.3g} deg over {len(Ts)} observations is below "
                                 f"{min_parallax_deg:g} deg, too little to triangulate")
    p = _triangulate(Ts, zs)
    if not np.all(np.isfinite(p)):
        raise TriangulationError(f"{who}: triangulated point is not finite (rays parallel)")
    depths = [(T[:3, :3].T @ (p - T[:3, 3]))[2] for T in Ts]
    if min(depths) < min_depth_m or max(depths) > max_depth_m:
        raise TriangulationError(f"{who}: triangulated depths {min(depths):.3g}..{max(depths):.3g} m outside "
                                 f"[{min_depth_m:g}, {max_depth_m:g}] m (behind a camera or too far)")
    return p


def _stereo_first_view(z: np.ndarray, T_world_cam: np.ndarray, cam: CameraModel, kernel, sigma: float):
    """World point of one stereo measurement from a camera pose, and its covariance from that measurement alone."""
    p_w = T_world_cam[:3, :3] @ backproject_stereo(z, cam) + T_world_cam[:3, 3]
    _, H = kernel.evaluate({"z": z[None]}, (T_world_cam[None], p_w[None]))
    H_p = H[1][0] / sigma
    return p_w, np.linalg.inv(H_p.T @ H_p)


def _gate_frame(k, G, known, second, pending, est, backend, kernel, sigma, cam, prob, mono, stats, new_lms, meas,
                created) -> None:
    """The outlier gate of one frame (module docstring): known-landmark observations and, for stereo,
    second views of pending tracks (point from the first view), all tested at one refined pose."""
    keys_k = [kk for kk, _ in known]
    cov_fn = getattr(backend, "landmark_covariances", None)
    pts = [backend.point(kk) for kk in keys_k]
    covs = list(cov_fn(keys_k)) if (cov_fn is not None and keys_k) else [np.zeros((3, 3))] * len(keys_k)
    for tid, _, _ in second:
        i, z1 = pending[tid][0]
        p_w, C = _stereo_first_view(z1, est[i], cam, kernel, sigma)
        pts.append(p_w)
        covs.append(C)
    zs = [zz for _, zz in known] + [zz for _, _, zz in second]
    res = gate_observations(kernel, np.stack(zs), G, np.stack(pts), sigma, np.stack(covs), prob=prob)
    stats.rejected_gate += res.n_rejected
    ok_known, ok_second = res.accept[:len(known)], res.accept[len(known):]
    meas.extend((MonoObs if mono else StereoObs)(X(k), kk, zz) for (kk, zz), ok in zip(known, ok_known) if ok)
    for (tid, key, z), ok, p_w in zip(second, ok_second, pts[len(known):]):
        if ok:
            i, z1 = pending.pop(tid)[0]
            new_lms[key] = p_w
            created.add(tid)
            meas.extend([StereoObs(X(i), key, z1), StereoObs(X(k), key, z)])
        else:  # the two views disagree: one is an outlier; start over from the newer one
            pending[tid] = [(k, z)]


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
    gate_kernel = MonoProjection() if mono else StereoProjection(cam.fx, cam.fy, cam.cx, cam.cy, cam.baseline)
    gate_sigma = cam.sigma_px / cam.fx if mono else cam.sigma_px
    for k in progress_frames(range(n)):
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
                if fe.mono_scale == "second-pose":
                    meas.append(PosePriorObs(X(1), gtsam.Pose3(dataset.T_world_cam[1]), GAUGE_SIGMAS))
                else:  # "distance" (checked by FrontEndParams)
                    d = float(np.linalg.norm(dataset.T_world_cam[1][:3, 3] - dataset.T_world_cam[0][:3, 3]))
                    meas.append(DistanceObs(X(0), X(1), d, fe.scale_sigma_m))
        else:
            T1, T2 = est[k - 1], est[k - 2]
            guess = gtsam.Pose3(T1 @ np.linalg.inv(T2) @ T1)
        G = guess.matrix()
        new_lms: dict[int, np.ndarray] = {}
        known: list[tuple[int, np.ndarray]] = []  # observations of existing landmarks awaiting the gate
        second: list[tuple[int, int, np.ndarray]] = []  # gated stereo: second views of pending tracks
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
                if not mono and not z[0] - z[1] > 0.0:
                    stats.rejected_disparity += 1
                    continue
                if fe.gate_prob is not None:
                    known.append((key, z))
                    continue
                meas.append(MonoObs(X(k), key, z) if mono else StereoObs(X(k), key, z))
                continue
            if not mono:
                if z[0] - z[1] < fe.min_disparity_px:
                    stats.rejected_disparity += 1
                    continue
                if fe.gate_prob is not None:  # start the landmark once a second view agrees with the first
                    if tid in pending:
                        second.append((tid, key, z))
                    else:
                        pending[tid] = [(k, z)]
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
                continue  # wait for more parallax
            try:
                p = triangulate(Ts, zs, 0.0, 0.2, fe.max_depth_m, key)
            except TriangulationError:
                stats.rejected_triangulation += 1
                pending.pop(tid)
                abandoned.add(tid)  # give the track up
                continue
            new_lms[key] = p
            created.add(tid)
            pending.pop(tid)
            meas.extend(MonoObs(X(i), key, zz) for i, zz in obs)
        if known or second:
            _gate_frame(k, G, known, second, pending, est, backend, gate_kernel, gate_sigma, cam, fe.gate_prob,
                        mono, stats, new_lms, meas, created)
        if fe.gate_prob is not None and not mono:  # a stereo track not seen in this frame has ended
            for t in [t for t, obs in pending.items() if obs[-1][0] < k]:
                del pending[t]
        stats.landmarks += len(new_lms)
        stats.measurements += sum(isinstance(m, (MonoObs, StereoObs)) for m in meas)
        try:
            step_ms[k] = backend.step(k, X(k), guess, new_lms, meas)
            T_est[k] = backend.pose(X(k)).matrix()
            P[k] = backend.covariance(X(k))
        except Exception as exc:
            raise RunAborted(k, n, float(dataset.times[k] - dataset.times[0]), exc,
                             partial=_vo_record(dataset, T_est, P, step_ms, stats, k, backend)) from exc
        est.append(T_est[k])
    return _vo_record(dataset, T_est, P, step_ms, stats, n, backend)


def _vo_record(dataset: VoDataset, T_est, P, step_ms, stats: FrontEndStats, k: int, backend=None) -> RunRecord:
    """The first ``k`` steps of a run as a :class:`RunRecord` (front-end counts and the back end's
    ``diagnostics()``, if it has them, as extras)."""
    diag = getattr(backend, "diagnostics", None)
    rec = RunRecord(t=dataset.times[:k].copy(), T_true=dataset.T_world_cam[:k].copy(), T_est=T_est[:k], P=P[:k],
                     step_ms=step_ms[:k], map_seed=dataset.map_seed, noise_seed=dataset.noise_seed,
                     extras={"rejected_disparity": np.array(stats.rejected_disparity),
                             "rejected_triangulation": np.array(stats.rejected_triangulation),
                             "rejected_depth": np.array(stats.rejected_depth),
                             "rejected_gate": np.array(stats.rejected_gate),
                             "landmarks": np.array(stats.landmarks), "measurements": np.array(stats.measurements)})
    if callable(diag):
        rec.extras.update({name: np.asarray(v) for name, v in diag().items()})
    return rec
