"""VINS simulation driver: one front end shared by every back end (:mod:`fejgraph.backends`).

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
- **window** and **ended tracks**: the back end's (:mod:`fejgraph.backends.vins`: its
  :class:`~fejgraph.backends.vins.WindowSchedule` and ``ended_tracks``).
- landmarks the back end removes (marginalized by MARG or by KEEP's track end, or discarded
  as degenerate) are forgotten: the feature's next observation starts a new landmark.

Recorded per step (:class:`fejgraph.metrics.RunRecord`): the latest clone's pose and its 6x6
covariance (GTSAM's chart ``[rot, trans]``), and the back end's time for optimization plus
marginalization (no covariance recovery).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from custom_factors.imu import ImuKeys, predict
from fejgraph.backends.measurements import ImuObs, MonoObs, StatePrior
from fejgraph.frontend.mono_tracker import MonoFeatureTracker, TrackerCounts
from fejgraph.metrics import RunRecord
from fejgraph.progress import frames as progress_frames
from sims.montecarlo import RunAborted
from sims.vins import VinsDataset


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
