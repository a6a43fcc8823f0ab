"""KITTI 00 stereo VO (the gtsam wheel's ``VO_*00.txt``) with every VO variant, compared with a full BA.

The data (:func:`fejgraph.io.kitti_vo.read_kitti_vo`): 135 camera poses (ids 0..153, some ids
skipped: the frames were subsampled), 88,781 rectified stereo measurements of 26,136 landmarks,
each row with the point triangulated in its camera's frame. There is no ground truth, so each
estimate is compared with the **reference**: the full bundle adjustment over every accepted
measurement (GTSAM Levenberg-Marquardt to convergence, the same gauge prior), as Dong-Si &
Mourikis compare with BA on New College.

Frames: the world is the first camera's frame (its pose in the file is the identity); KITTI's
camera frame is x right, y down, z forward, so **elevation is -y** (world frame). The 10 Hz
stamps are ``t = 0.1 pose_id`` s (a skipped id is a 0.2 s gap).

Front end (:mod:`realdata.kitti_frontend`): a disparity and a chi-square gate, run once and shared by
every variant, so that all variants see exactly the same measurements.

Back end (:func:`run_kitti_variant`), per variant, through the VO back-end interface
(``step(k, pose_key, pose_guess, new_landmarks, measurements)``, ``pose``, ``covariance``):

- frame 0: the file's first pose (the identity) with a gauge prior (sigmas 1e-3 rad / 1e-3 m);
- frame 1: the back end's estimate of frame 0 (zero velocity); later frames: constant velocity
  from the back end's own two latest estimates, scaled by the pose-id gaps:
  ``T_k = T_{k-1} Exp(r Log(T_{k-2}^-1 T_{k-1}))``, ``r = (id_k - id_{k-1}) / (id_{k-1} - id_{k-2})``.
  Never the file's camera poses beyond the first.
- new landmarks: ``T_guess p_cam`` of their first accepted row, with the back end's own guess;
- stereo noise: isotropic ``sigma_px`` = 1 px (GTSAM's ``StereoVOExample_large``).

Evaluation against the reference, gauge fixed by the same first-pose prior (alignment ``none``),
of the **online** estimate (the latest pose after each step, what a fixed-lag smoother outputs):
per-pose distance (``ate_pos_m`` = RMS, ``final_dist_m``), rotation (``ate_rot_deg``), elevation
error (``elevation_rms_m``, ``elevation_final_m``: estimate minus reference, of ``-y``), RPE over
10 m and 50 m of path, and NEES of the estimate against the reference with the covariance the
variant reports (6 dof, and its orientation / world-position parts; frame 0, held by the gauge
prior, left out of the means). ``nees_mean_rescaled`` scales the covariance by the BA's
a-posteriori variance factor: the measurements fit to about 0.3 px, not the nominal 1 px. NEES
against the BA is not NEES against the truth: for a consistent estimator the difference to the
BA has covariance about ``P_variant - P_BA``, so its mean should fall *below* 6. ``lagged``
repeats the distance for each pose's last estimate before it leaves the window (the smoothed
fixed-lag output; where marginalization shows most, since the online estimate of the newest
pose is nearly the same for every variant).
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from fejgraph.backends.factory import make_vo_backend
from fejgraph.backends.measurements import CameraModel, PosePrior, StereoObs
from fejgraph.engine import Smoother as EngineSmoother
from fejgraph.errors import FejgraphError
from fejgraph.io.results import read_json, read_npz, write_npz
from fejgraph.io.trajectory import Trajectory, write_tum
from fejgraph.metrics import nees, nees_pos_world, nees_rot, pose_errors
from fejgraph.nullspace import GAUGE_SIGMAS
from fejgraph.progress import frames as progress_frames
from fejgraph.progress import run_label
from fejgraph.variants import Variant
from realdata.kitti_frontend import (KITTI_RATE_HZ, KittiFrontEnd, KittiFrontEndParams, cv_prediction, gap_ratio,
                                     kitti_front_end)
from realdata.report import (evaluate_trajectory, figure_errors_over_time, figure_nees_over_time,
                                      figure_trajectories_vs_reference, format_results_table, write_json)
from fejgraph.trajectory_metrics import Alignment

__all__ = ["VARIANTS", "GAUGE_SIGMAS", "FLU_FROM_CAMERA", "kitti_backend", "KittiVariantRun", "run_kitti_variant",
           "reference_bundle_adjustment", "evaluate_against_reference", "run_kitti", "write_kitti_report",
           "format_kitti_table"]

VARIANTS: tuple[str, ...] = ("fej", "standard", "fixed", "batch", "lock-batch", "lock-incremental")
#: KITTI camera frame (x right, y down, z forward) to forward-left-up, for the figures.
FLU_FROM_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
RPE_DELTAS_M = (10.0, 50.0)


# ---------------------------------------------------------------------------- back ends
def kitti_backend(variant: str, cal, sigma_px: float, window: int, batch_backend: str = "smoother"):
    """The VO back end of ``variant`` for the stereo calibration ``cal`` (``fx, fy, cx, cy, baseline``) with
    ``sigma_px`` pixel noise (:func:`fejgraph.backends.make_vo_backend`): our smoother for fej / standard /
    fixed / batch (KEEP; BATCH on ``batch_backend``), GTSAM's fixed-lag smoothers for lock-*."""
    cam = CameraModel(cal.fx, cal.fy, cal.cx, cal.cy, cal.baseline, sigma_px)
    return make_vo_backend(Variant.parse(variant), cam, False, window, batch_backend=batch_backend)


@dataclass
class KittiVariantRun:
    """One variant's run: online estimates ``T_est`` and covariances ``P`` of the latest pose per step,
    ``T_lagged`` each pose's last estimate in the window, ``step_ms``, and ``error`` if it failed at
    step ``len(t)`` (the arrays then stop there)."""

    variant: str
    t: np.ndarray
    T_est: np.ndarray
    P: np.ndarray
    T_lagged: np.ndarray
    step_ms: np.ndarray
    wall_s: float
    cpu_s: float
    wall_total_s: float
    error: str | None = None
    T_final: np.ndarray | None = None   #: BATCH only: every pose at the end


def _engine_keep(backend, retire: bool) -> None:
    """A back end on :class:`fejgraph.engine.Smoother`: no observability monitor (KITTI reports none) and,
    with ``retire``, KEEP by retired poses (:attr:`fejgraph.backends.vo.SmootherVoBackend.keep`)."""
    backend.smoother.monitor = None
    if retire and hasattr(backend, "keep"):
        backend.keep = "retire"


def run_kitti_variant(fe: KittiFrontEnd, data, variant: str, window: int = 40,
                      progress: Callable[[int, int], None] | None = None, sparse_keep: bool = True,
                      make_backend: Callable = kitti_backend) -> KittiVariantRun:
    """Run one variant over the front end's frames (module docstring). A failure stops the run and is
    recorded in ``error``; what ran so far is kept. ``sparse_keep``: a back end on our smoother
    retires its leaving poses (:func:`fejgraph.engine.marginalize.keep_retire`: KEEP's information
    without a prior dense over ~550 landmarks); ``False``: KEEP's dense prior. ``make_backend(variant,
    calibration, sigma_px, window)``: the back end (default :func:`kitti_backend`)."""
    cal, fac = data.calibration, data.factors
    sigma = fe.params.sigma_px
    backend = make_backend(variant, cal, sigma, window)
    if isinstance(getattr(backend, "smoother", None), EngineSmoother):
        _engine_keep(backend, sparse_keep)
    lag = None if variant == "batch" else window
    n = len(fe.frames)
    ids = [f.pose_id for f in fe.frames]
    T_est, P, T_lag = np.zeros((n, 4, 4)), np.zeros((n, 6, 6)), np.zeros((n, 4, 4))
    step_ms = np.zeros(n)
    z_all = np.stack([fac.uL, fac.uR, fac.v], 1)
    error, done = None, 0
    T_final = None
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    cov_cpu = 0.0
    cov_wall = 0.0
    for k, fr in enumerate(progress_frames(fe.frames)):
        meas = []
        if k == 0:
            guess = gtsam.Pose3(np.asarray(data.poses.get(fr.pose_id, np.eye(4)), float))
            meas.append(PosePrior(X(0), guess, GAUGE_SIGMAS))
        elif k == 1:
            guess = gtsam.Pose3(T_est[0])
        else:
            guess = gtsam.Pose3(cv_prediction(T_est[k - 1], T_est[k - 2], gap_ratio(ids, k)))
        G = guess.matrix()
        rows = fr.rows
        lids = fac.landmark_id[rows]
        new_rows = rows[fr.new]
        new_lms = {L(int(l)): G[:3, :3] @ p + G[:3, 3] for l, p in zip(fac.landmark_id[new_rows], fac.p_cam[new_rows])}
        meas.extend(StereoObs(X(k), L(int(l)), z) for l, z in zip(lids, z_all[rows]))
        try:
            step_ms[k] = backend.step(k, X(k), guess, new_lms, meas)
            T_est[k] = backend.pose(X(k)).matrix()
            c0, w0 = time.process_time(), time.perf_counter()
            P[k] = backend.covariance(X(k))
            cov_cpu += time.process_time() - c0
            cov_wall += time.perf_counter() - w0
            j = k - window + 1 if lag is not None else None
            if j is not None and j >= 0:
                T_lag[j] = backend.pose(X(j)).matrix()
        except (FejgraphError, RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
            error = f"step {k} (pose id {fr.pose_id}): {type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
            break
        done = k + 1
        if progress:
            progress(k + 1, n)
    if error is None:
        first = 0 if lag is None else max(n - window + 1, 0)
        try:
            for j in range(first, n):
                T_lag[j] = backend.pose(X(j)).matrix()
            if lag is None:
                T_final = T_lag.copy()
        except (FejgraphError, RuntimeError) as exc:  # pragma: no cover - defensive
            error = f"final query: {type(exc).__name__}: {exc}"
    wall_total = time.perf_counter() - t_wall
    cpu = time.process_time() - t_cpu - cov_cpu
    t = np.array([f.t for f in fe.frames[:done]])
    return KittiVariantRun(variant, t, T_est[:done], P[:done], T_lag[:done], step_ms[:done],
                           float(step_ms[:done].sum() / 1e3), cpu, wall_total, error, T_final)


# ---------------------------------------------------------------------------- reference
def reference_bundle_adjustment(fe: KittiFrontEnd, data, T_init: np.ndarray | None = None,
                                max_iterations: int = 100) -> tuple[np.ndarray, dict]:
    """Full BA over every accepted measurement: native ``GenericStereoFactor3D`` (``sigma_px``),
    the gauge prior on frame 0, GTSAM Levenberg-Marquardt (relative and absolute tolerance 1e-8)
    from ``T_init`` (e.g. BATCH's final poses; default: the front end's tracked poses) with the
    landmarks at ``T_init p_cam`` of their first accepted row. Returns ``(T_ref (n,4,4), info)``."""
    cal, fac = data.calibration, data.factors
    K = gtsam.Cal3_S2Stereo(cal.fx, cal.fy, cal.skew, cal.cx, cal.cy, cal.baseline)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, fe.params.sigma_px)
    T0 = fe.T_track if T_init is None else np.asarray(T_init, float)
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    n = len(fe.frames)
    first = np.asarray(data.poses.get(fe.frames[0].pose_id, np.eye(4)), float)
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(first), gtsam.noiseModel.Diagonal.Sigmas(GAUGE_SIGMAS)))
    for k, fr in enumerate(fe.frames):
        v.insert(X(k), gtsam.Pose3(T0[k]))
        for r, is_new in zip(fr.rows, fr.new):
            lid = int(fac.landmark_id[r])
            if is_new:
                v.insert(L(lid), gtsam.Point3(*(T0[k][:3, :3] @ fac.p_cam[r] + T0[k][:3, 3])))
            g.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(float(fac.uL[r]), float(fac.uR[r]), float(fac.v[r])),
                                              noise, X(k), L(lid), K))
    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(max_iterations)
    p.setRelativeErrorTol(1e-8)
    p.setAbsoluteErrorTol(1e-8)
    t0 = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(g, v, p)
    e0 = g.error(v)
    res = opt.optimize()
    n_lm = int(v.size() - n)
    redundancy = 3 * (int(g.size()) - 1) + 6 - 6 * n - 3 * n_lm
    vf = 2.0 * g.error(res) / redundancy if redundancy > 0 else float("nan")
    info = {"factors": int(g.size()), "landmarks": n_lm, "poses": n, "error_initial": e0,
            "error_final": g.error(res), "iterations": int(opt.iterations()), "wall_s": time.perf_counter() - t0,
            "redundancy": redundancy, "variance_factor": vf, "sigma_px_posterior": fe.params.sigma_px * np.sqrt(vf)}
    T_ref = np.stack([res.atPose3(X(k)).matrix() for k in range(n)])
    return T_ref, info


# ---------------------------------------------------------------------------- evaluation
def _traj(t, T) -> Trajectory:
    return Trajectory.from_poses(t, T)


def evaluate_against_reference(run: KittiVariantRun, T_ref: np.ndarray, t_ref: np.ndarray,
                               variance_factor: float = 1.0) -> tuple[dict, dict]:
    """Metrics of one run against the reference (module docstring) and its series for the figures.

    ``nees_mean_rescaled`` is the mean NEES with the covariance scaled by the reference BA's
    a-posteriori variance factor ``2 E / r`` (``E`` its final error, ``r`` its redundancy): the
    wheel's measurements fit far better than the nominal 1 px, which only scales the covariance.
    """
    m = len(run.t)
    out: dict = {"variant": run.variant, "policy": None if run.variant in ("batch", "lock-batch", "lock-incremental")
                 else "keep", "steps": m, "failed": run.error}
    if m < 2:
        out.update({"ate_pos_m": None, "ate_rot_deg": None, "alignment": Alignment.NONE.value, "rpe": {}})
        return out, {}
    ref = _traj(t_ref, T_ref)
    entry, ser = evaluate_trajectory(_traj(run.t, run.T_est), ref, Alignment.NONE, rpe_deltas_m=RPE_DELTAS_M)
    d = np.linalg.norm(run.T_est[:, :3, 3] - T_ref[:m, :3, 3], axis=1)
    up_e, up_r = -run.T_est[:, 1, 3], -T_ref[:m, 1, 3]
    xi = pose_errors(run.T_est, T_ref[:m])
    e6 = nees(xi, run.P)
    # frame 0 is held by the gauge prior (error and covariance ~0): left out of the NEES means
    er = nees_rot(xi, run.P)[1:]
    ep = nees_pos_world(run.T_est, T_ref[:m], run.P)[1:]
    lag_ok = np.any(run.T_lagged[:, 3, 3] != 0) and np.all(run.T_lagged[:, 3, 3] == 1.0)
    lag, dl = {}, None
    if lag_ok:
        dl = np.linalg.norm(run.T_lagged[:, :3, 3] - T_ref[:m, :3, 3], axis=1)
        lag = {"dist_rms_m": float(np.sqrt(np.mean(dl**2))), "final_dist_m": float(dl[-1]),
               "elevation_final_m": float(-run.T_lagged[-1, 1, 3] + T_ref[m - 1, 1, 3])}
    entry.pop("rpe_pos", None)
    out.update(entry)
    out.update({
        "final_dist_m": float(d[-1]), "max_dist_m": float(d.max()),
        "elevation_rms_m": float(np.sqrt(np.mean((up_e - up_r) ** 2))), "elevation_final_m": float(up_e[-1] - up_r[-1]),
        "nees_mean": float(np.mean(e6[1:])), "nees_median": float(np.median(e6[1:])),
        "nees_rot_mean": float(np.mean(er)), "nees_pos_mean": float(np.mean(ep)),
        "nees_mean_rescaled": float(np.mean(e6[1:]) / variance_factor),
        "lagged": lag,
    })
    series = {"t": run.t, "dist": d, "rot": ser["rot_err_deg"], "elev": up_e - up_r, "nees": e6,
              "pos": run.T_est[:, :3, 3], "lagged": dl}
    return out, series


# ---------------------------------------------------------------------------- the whole run
def run_kitti(data, variants: Sequence[str], out_dir: str | Path | None = None, window: int = 40,
              fe_params: KittiFrontEndParams = KittiFrontEndParams(), figures: bool = True,
              log: Callable[[str], None] | None = None, sparse_keep: bool = True,
              batch_backend: str = "smoother") -> dict:
    """Front end once, every variant (:func:`kitti_backend`, BATCH on ``batch_backend``), the reference BA,
    metrics; writes ``summary.json``,
    ``trajectories/<variant>.tum`` (+ ``reference.tum``, ``front_end.tum``), ``runs/<variant>.npz``
    (``t, T_est, P, T_lagged, step_ms``; ``reference.npz``: ``t, T_ref, T_front_end``), ``trajectories.png``
    (top / side views in forward-left-up), ``errors.png`` (distance, rotation, elevation error
    over time) and ``nees.png`` when ``out_dir`` is given. Returns the summary."""
    for v in variants:
        if v not in VARIANTS:
            raise FejgraphError(f"unknown KITTI variant {v!r}; choose from {', '.join(VARIANTS)}")
    say = log or (lambda s: None)
    fe = kitti_front_end(data, fe_params)
    st = fe.stats
    say(f"front end: {st['frames']} frames, {st['rows']} rows, rejected {st['rejected_disparity']} (disparity) "
        f"+ {st['rejected_chi2']} (chi2) = {100 * st['gated_fraction']:.2f} %, {fe.wall_s:.1f} s")
    t = fe.t
    duration = float(t[-1] - t[0]) + 1.0 / KITTI_RATE_HZ if len(t) else 0.0
    runs: dict[str, KittiVariantRun] = {}
    for v in variants:
        say(f"running {v} ...")
        with run_label(v):
            r = run_kitti_variant(fe, data, v, window, sparse_keep=sparse_keep,
                                  make_backend=functools.partial(kitti_backend, batch_backend=batch_backend))
        runs[v] = r
        say(f"  {v}: {len(r.t)}/{len(t)} steps, {r.wall_s:.1f} s in steps ({r.wall_total_s:.1f} s with covariances)"
            + (f"; FAILED {r.error}" if r.error else ""))
    init = runs["batch"].T_final if "batch" in runs and runs["batch"].T_final is not None else None
    T_ref, ba = reference_bundle_adjustment(fe, data, init)
    ba["initialized_from"] = "batch" if init is not None else "front end"
    say(f"reference BA: {ba['iterations']} iterations, error {ba['error_initial']:.1f} -> {ba['error_final']:.1f}, "
        f"{ba['wall_s']:.1f} s")
    summary = {
        "config": {"experiment": "kitti", "sequence": "00", "frames": len(t), "pose_ids": [int(fe.frames[0].pose_id),
                   int(fe.frames[-1].pose_id)] if fe.frames else [], "duration_s": duration, "rate_hz": KITTI_RATE_HZ,
                   "window": window, "variants": list(variants), "policy": "keep",
                   "keep": "sparse (retired poses, fejgraph.engine.marginalize.keep_retire)" if sparse_keep else "dense prior",
                   "reference": "full bundle adjustment over all accepted measurements (GTSAM LM)",
                   "alignment": "none (gauge fixed by the same first-pose prior)",
                   "elevation": "-y of the world frame (the first KITTI camera frame: x right, y down, z forward)",
                   "realtime_factor": "duration_s / wall_s (> 1: faster than real time); wall_s = optimization + "
                                      "marginalization (no covariance recovery)",
                   "front_end": {k: getattr(fe_params, k) for k in fe_params.__dataclass_fields__},
                   "rpe_deltas_m": list(RPE_DELTAS_M)},
        "front_end": st,
        "reference": ba,
    }
    if out_dir is not None:
        out = Path(out_dir)
        (out / "runs").mkdir(parents=True, exist_ok=True)
        write_npz(out / "runs" / "reference.npz", True, t=t, T_ref=T_ref, T_front_end=fe.T_track)
        for v, r in runs.items():
            _save_run(out / "runs" / f"{v}.npz", r)
    return _finish(summary, runs, t, T_ref, fe.T_track, out_dir, figures)


def _save_run(path: Path, r: KittiVariantRun) -> None:
    write_npz(path, True, variant=r.variant, t=r.t, T_est=r.T_est, P=r.P, T_lagged=r.T_lagged, step_ms=r.step_ms,
              wall_s=r.wall_s, cpu_s=r.cpu_s, wall_total_s=r.wall_total_s, error=r.error or "",
              T_final=r.T_final if r.T_final is not None else np.zeros((0, 4, 4)))


_KITTI_RUN = {"t": ("n",), "T_est": ("n", 4, 4), "P": ("n", 6, 6), "T_lagged": ("n", 4, 4), "step_ms": ("n",)}


def _load_run(path: Path) -> KittiVariantRun:
    z = read_npz(path, _KITTI_RUN, ("t", "step_ms"), min_len=0)
    T_final = z["T_final"] if len(z["T_final"]) else None
    return KittiVariantRun(str(z["variant"]), z["t"], z["T_est"], z["P"], z["T_lagged"], z["step_ms"],
                           float(z["wall_s"]), float(z["cpu_s"]), float(z["wall_total_s"]), str(z["error"]) or None,
                           T_final)


def _finish(summary: dict, runs: Mapping[str, KittiVariantRun], t, T_ref, T_fe, out_dir, figures: bool) -> dict:
    """Metrics of every run into ``summary["results"]``; TUM files, figures and ``summary.json``."""
    cfg, ba = summary["config"], summary["reference"]
    duration, window = cfg["duration_s"], cfg["window"]
    results, series = {}, {}
    for v, r in runs.items():
        res, ser = evaluate_against_reference(r, T_ref, t, ba["variance_factor"])
        res.update({"wall_s": r.wall_s, "cpu_s": r.cpu_s, "wall_total_s": r.wall_total_s,
                    "duration_s": duration, "realtime_factor": duration / r.wall_s if r.wall_s > 0 else None,
                    "gated_fraction": summary["front_end"]["gated_fraction"],
                    "step_ms_median": float(np.median(r.step_ms)) if len(r.step_ms) else None,
                    "step_ms_p95": float(np.percentile(r.step_ms, 95)) if len(r.step_ms) else None,
                    "window": None if v == "batch" else window})
        results[v], series[v] = res, ser
    fe_dist = np.linalg.norm(T_fe[:, :3, 3] - T_ref[:, :3, 3], axis=1)
    summary["front_end"].update({"dist_to_reference_rms_m": float(np.sqrt(np.mean(fe_dist**2))),
                                 "final_dist_m": float(fe_dist[-1])})
    summary["results"] = results
    if out_dir is None:
        return summary
    out = Path(out_dir)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    write_tum(out / "trajectories" / "reference.tum", _traj(t, T_ref))
    write_tum(out / "trajectories" / "front_end.tum", _traj(t, T_fe))
    for v, r in runs.items():
        if len(r.t):
            write_tum(out / "trajectories" / f"{v}.tum", _traj(r.t, r.T_est))
    ok = {v: s for v, s in series.items() if s}
    if figures and ok:
        figure_trajectories_vs_reference(out / "trajectories.png", T_ref[:, :3, 3],
                                         {v: s["pos"] for v, s in ok.items()}, "reference (full BA)", "KITTI 00: online estimates vs the full BA "
                                         "(forward-left-up: x forward, y left, z up)", frame=FLU_FROM_CAMERA,
                                         side_equal_aspect=False)
        lagged_label = "distance to BA when leaving\nthe window [m] (log)"
        panels = {"distance to BA [m]": {v: (s["t"], s["dist"]) for v, s in ok.items()},
                  "rotation error [deg]": {v: (s["t"], s["rot"]) for v, s in ok.items()},
                  "elevation error [m]": {v: (s["t"], s["elev"]) for v, s in ok.items()}}
        lagged = {v: (s["t"], np.maximum(s["lagged"], 1e-9)) for v, s in ok.items()
                  if s["lagged"] is not None and v != "batch"}
        if lagged:
            panels[lagged_label] = lagged
        figure_errors_over_time(out / "errors.png", panels,
                                "KITTI 00: online estimate (top three) and last in-window estimate minus the full BA",
                                log={lagged_label: True})
        figure_nees_over_time(out / "nees.png", {v: s["t"][1:] for v, s in ok.items()},
                              {v: s["nees"][1:] for v, s in ok.items()}, 6,
                              "KITTI 00: NEES of the online estimate against the full BA", ylim_bottom=1e-3)
    summary["files"] = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()
                              and p.name != "summary.json") + ["summary.json"]
    write_json(out / "summary.json", summary)
    return summary


def write_kitti_report(out_dir: str | Path, figures: bool = True) -> dict:
    """Recompute the metrics, TUM files and figures of a results folder from its ``runs/*.npz`` and the
    configuration, front-end and reference sections of its ``summary.json`` (nothing is rerun)."""
    out = Path(out_dir)
    old = read_json(out / "summary.json")
    ref = read_npz(out / "runs" / "reference.npz", {"t": ("n",), "T_ref": ("n", 4, 4), "T_front_end": ("n", 4, 4)},
                   ("t", "T_ref"))
    runs = {}
    for v in old["config"]["variants"]:
        path = out / "runs" / f"{v}.npz"
        if path.exists():
            runs[v] = _load_run(path)
    summary = {k: old[k] for k in ("config", "front_end", "reference")}
    return _finish(summary, runs, ref["t"], ref["T_ref"], ref["T_front_end"], out, figures)


KITTI_COLUMNS = (("dist RMS [m]", "ate_pos_m", ".5f"), ("final [m]", "final_dist_m", ".2e"),
                 ("rot RMS [deg]", "ate_rot_deg", ".4f"), ("elev final [m]", "elevation_final_m", "+.2e"),
                 ("NEES", "nees_mean", ".3f"), ("NEES/vf", "nees_mean_rescaled", ".2f"),
                 ("lagged RMS [m]", "lagged.dist_rms_m", ".2e"), ("lagged final [m]", "lagged.final_dist_m", ".2e"),
                 ("wall [s]", "wall_s", ".1f"), ("RT factor", "realtime_factor", ".2f"), ("steps", "steps", "d"))


def format_kitti_table(summary: Mapping) -> str:
    return format_results_table(summary["results"], KITTI_COLUMNS)
