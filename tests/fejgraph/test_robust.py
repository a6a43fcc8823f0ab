"""Outliers: robust kernels (fejgraph.robust) against GTSAM's robust noise models, our smoother with
robust factors, the chi-square gate (fejgraph.frontend.gating), the simulator's outlier option and the VO front end's gate."""
from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X
from scipy.stats import chi2

from custom_factors.kernels import StereoProjection
from fejgraph.frontend.gating import chi2_threshold, gate, gate_observations, refine_pose
from fejgraph.policies import keep_marginalize
from fejgraph.robust import Cauchy, Huber, robust_kernel
from fejgraph.engine import LMSettings, Smoother
from fejgraph.variants import Variant
from sims.vo_room import VoRoomConfig, build_vo_room
from fejgraph.backends.vo import SmootherVoBackend
from sims.vo_run import FrontEndParams, run_vo

KINDS = [Huber(1.5), Cauchy(2.0)]


@pytest.mark.parametrize("rob", KINDS, ids=["huber", "cauchy"])
def test_weight_and_loss_equal_gtsam(rob):
    g = rob.gtsam()
    r = np.concatenate([np.linspace(0, 10, 41), [rob.k, 1e3]])
    np.testing.assert_allclose(rob.weight(r), [g.weight(x) for x in r], rtol=1e-14)
    np.testing.assert_allclose(rob.loss(r), [g.loss(x) for x in r], rtol=1e-14, atol=1e-300)
    # rho'(r) = w(r) r (the IRLS identity)
    h = 1e-6
    x = np.linspace(0.1, 8, 20)
    np.testing.assert_allclose((rob.loss(x + h) - rob.loss(x - h)) / (2 * h), rob.weight(x) * x, rtol=1e-6)


def test_chi_square_thresholds():
    assert robust_kernel("huber", 3).k == pytest.approx(np.sqrt(chi2.ppf(0.95, 3)))
    assert robust_kernel("Cauchy", 2, prob=0.9) == Cauchy(float(np.sqrt(chi2.ppf(0.9, 2))))
    assert robust_kernel(None, 3) is None and robust_kernel(Huber(2.0), 3) == Huber(2.0)
    assert chi2_threshold(3, 0.99) == pytest.approx(11.344866730144373)


FX, FY, CX, CY, B = 500.0, 500.0, 207.1, 207.1, 0.12
SIGMA_PX = 1.0


def stereo_problem(n_poses=6, n_points=40, seed=0):
    """Cameras stepping sideways along x looking down +z at points 4-8 m away; noisy stereo measurements."""
    rng = np.random.default_rng(seed)
    poses = [np.eye(4) for _ in range(n_poses)]
    for i, T in enumerate(poses):
        T[:3, :3] = gtsam.Rot3.RzRyRx(0.02 * i, -0.03 * i, 0.01 * i).matrix()
        T[:3, 3] = [0.3 * i, 0.02 * i, 0.0]
    pts = np.column_stack([rng.uniform(-2, 3.5, n_points), rng.uniform(-1.5, 1.5, n_points), rng.uniform(4, 8, n_points)])
    kern = StereoProjection(FX, FY, CX, CY, B)
    obs = []
    for i, T in enumerate(poses):
        for j, p in enumerate(pts):
            z, _ = kern.evaluate({"z": np.zeros((1, 3))}, (T[None], p[None]), jacobians=False)
            if rng.random() < 0.8:
                obs.append((i, j, z[0] + rng.normal(0, SIGMA_PX, 3)))
    return poses, pts, obs


def _with_outliers(obs, every=7, shift=(25.0, 0.0, -20.0)):
    return [(i, j, z + np.asarray(shift) if n % every == 0 else z) for n, (i, j, z) in enumerate(obs)]


def _graph(poses, obs, robust) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """GTSAM's stereo factors (``robust``: None, or a fejgraph.robust kernel spec with the study's threshold)
    and a prior on x0; initial values near the truth (seeded)."""
    rng = np.random.default_rng(1)
    K = gtsam.Cal3_S2Stereo(FX, FY, 0.0, CX, CY, B)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, SIGMA_PX)
    rob = robust_kernel(robust, 3)
    if rob is not None:
        noise = gtsam.noiseModel.Robust.Create(rob.gtsam(), noise)
    graph = gtsam.NonlinearFactorGraph()
    for i, j, z in obs:
        graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(*z), noise, X(i), L(j), K))
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(poses[0]), gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 1e-3))))
    init = gtsam.Values()
    for i, T in enumerate(poses):
        init.insert(X(i), gtsam.Pose3(T).retract(rng.normal(0, 0.01, 6)) if i else gtsam.Pose3(T))
    for j in sorted({j for _, j, _ in obs}):
        init.insert(L(j), PTS[j] + rng.normal(0, 0.1, 3))
    return graph, init


POSES, PTS, OBS = stereo_problem()


def _engine(graph, init, lm=LMSettings()) -> Smoother:
    sm = Smoother(Variant.FEJ, lm)
    sm.insert(init)
    sm.add_factors([graph.at(i) for i in range(graph.size())])
    return sm


def test_robust_smoother_equals_gtsam_lm_with_robust_stereo_factors():
    """Our smoother minimizes GTSAM's robust cost (the loss, not the reweighted square): the same optimum as
    GTSAM's Levenberg-Marquardt on the same graph with outliers."""
    graph, init = _graph(POSES[:5], [o for o in _with_outliers(OBS) if o[0] < 5], "huber")
    sm = _engine(graph, init, LMSettings(max_iterations=100, relative_error_tol=1e-12, absolute_error_tol=1e-14))
    assert sm.error() == pytest.approx(graph.error(init), rel=1e-12)
    p = gtsam.LevenbergMarquardtParams()
    p.setRelativeErrorTol(1e-12)
    p.setAbsoluteErrorTol(1e-14)
    p.setMaxIterations(100)
    ref = gtsam.LevenbergMarquardtOptimizer(graph, init, p).optimize()
    sm.optimize()
    for i in range(5):
        assert np.abs(ref.atPose3(X(i)).localCoordinates(sm.estimate(X(i)))).max() < 1e-6
    for j in {j for i, j, _ in OBS if i < 5}:
        assert np.abs(ref.atPoint3(L(j)) - sm.estimate(L(j))).max() < 1e-5


@pytest.mark.parametrize("robust", ["huber", "cauchy"])
def test_robust_kernel_resists_outliers_and_marginalizes(robust):
    bad = _with_outliers(OBS, every=5)

    def solve(o, rob):
        sm = _engine(*_graph(POSES, o, rob), LMSettings(max_iterations=30))
        sm.optimize()
        return sm, max(np.linalg.norm(gtsam.Pose3(POSES[i]).localCoordinates(sm.estimate(X(i)))) for i in range(6))

    _, err_clean = solve(OBS, None)
    _, err_gauss = solve(bad, None)
    sm, err_rob = solve(bad, robust)
    assert err_rob < 0.3 * err_gauss and err_rob < 3 * err_clean + 1e-3
    res = keep_marginalize(sm, [X(0)])   # the robust factors' information at the estimate enters the prior
    assert res.prior_slots and not sm.exists(X(0))
    sm.optimize()
    C = sm.covariance(X(5))
    assert np.all(np.linalg.eigvalsh(C) > 0)


# ---------------------------------------------------------------------------- gating
def _stereo_views(rng, n):
    """``n`` random stereo views of one point each, noisy, every third with an outlier of positive disparity:
    the kernel, its measurements and the ``(poses, points)`` it evaluates."""
    kern = StereoProjection(FX, FY, CX, CY, B)
    T = np.stack([gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.normal(0, 0.1, 3)), rng.normal(0, 0.5, 3)).matrix() for _ in range(n)])
    p = np.stack([T[i, :3, :3] @ np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(3, 9)]) + T[i, :3, 3]
                  for i in range(n)])
    z, _ = kern.evaluate({"z": np.zeros((n, 3))}, (T, p), jacobians=False)
    z += rng.normal(0, 1.0, z.shape)
    z[::3] += rng.normal(0, 30.0, z[::3].shape) * np.array([1.0, 0.0, 1.0])
    return kern, {"z": z}, (T, p)


def test_gate_is_mahalanobis_with_propagated_covariances():
    rng = np.random.default_rng(2)
    kern, meas, cur = _stereo_views(rng, 12)
    Pp = np.stack([np.diag(rng.uniform(0.01, 0.2, 3)) for _ in range(12)])
    Px = np.diag(np.r_[np.full(3, 1e-5), np.full(3, 1e-4)])
    res = gate(kern, meas, cur, SIGMA_PX, [Px, Pp], prob=0.99)
    e, H = kern.evaluate(meas, cur)
    for i in range(12):
        S = SIGMA_PX**2 * np.eye(3) + H[0][i] @ Px @ H[0][i].T + H[1][i] @ Pp[i] @ H[1][i].T
        assert res.d2[i] == pytest.approx(e[i] @ np.linalg.solve(S, e[i]), rel=1e-9)
    assert res.threshold == pytest.approx(chi2.ppf(0.99, 3)) and np.array_equal(res.accept, res.d2 <= res.threshold)
    assert res.n_rejected == int(np.sum(~res.accept)) and res.n_rejected >= 2  # the injected outliers


def test_gate_false_alarm_rate_and_outliers_after_pose_refinement():
    """Inliers from a perturbed predicted pose: after the pose-only refinement the gate rejects about 1 - prob of
    them, and every gross outlier."""
    rng = np.random.default_rng(11)
    kern = StereoProjection(FX, FY, CX, CY, B)
    T = np.eye(4)
    n, n_out = 400, 20
    p_cam = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(4, 8, n)])
    z, _ = kern.evaluate({"z": np.zeros((n, 3))}, (np.broadcast_to(T, (n, 4, 4)), p_cam), jacobians=False)
    z += rng.normal(0, SIGMA_PX, z.shape)
    out = rng.choice(n, n_out, replace=False)
    z[out, 0] = rng.uniform(0, 2 * CX, n_out)
    z[out, 1] = z[out, 0] * rng.uniform(0, 1, n_out)
    z[out, 2] = rng.uniform(0, 2 * CY, n_out)
    T_pred = T @ gtsam.Pose3.Expmap(np.r_[0.01, -0.01, 0.005, 0.05, -0.03, 0.02]).matrix()
    T_ref = refine_pose(kern, {"z": z}, T_pred, p_cam, SIGMA_PX)
    assert np.abs(gtsam.Pose3(T).localCoordinates(gtsam.Pose3(T_ref))).max() < 5e-3
    res = gate_observations(kern, z, T_pred, p_cam, SIGMA_PX, prob=0.99)
    inl = np.setdiff1d(np.arange(n), out)
    assert not res.accept[out].any()
    assert 0.0 <= 1 - res.accept[inl].mean() < 0.035
    at_pred = gate_observations(kern, z, T_pred, p_cam, SIGMA_PX, prob=0.99, refine=False)
    assert at_pred.T_refined is None and at_pred.n_rejected > res.n_rejected  # the prediction error alone fails many
    assert gate_observations(kern, np.zeros((0, 3)), T, np.zeros((0, 3)), 1.0).n_rejected == 0


# ---------------------------------------------------------------------------- simulation and front end
def test_outlier_fraction_seeded_by_noise_seed_and_inliers_unchanged():
    cfg = VoRoomConfig(camera="stereo", duration_s=6.0)
    clean = build_vo_room(cfg, 1, 2)
    dirty = build_vo_room(dataclasses.replace(cfg, outlier_fraction=0.1), 1, 2)
    again = build_vo_room(dataclasses.replace(cfg, outlier_fraction=0.1), 1, 2)
    other = build_vo_room(dataclasses.replace(cfg, outlier_fraction=0.1), 1, 3)
    flags = np.concatenate([f.outlier for f in dirty.frames])
    assert 0.07 < flags.mean() < 0.13 and not np.concatenate([f.outlier for f in clean.frames]).any()
    assert np.array_equal(flags, np.concatenate([f.outlier for f in again.frames]))
    assert not np.array_equal(flags, np.concatenate([f.outlier for f in other.frames]))
    cm = cfg.camera_model
    for fc, fd in zip(clean.frames, dirty.frames):
        np.testing.assert_array_equal(fc.z[~fd.outlier], fd.z[~fd.outlier])
        np.testing.assert_array_equal(fc.z_true, fd.z_true)
        zo = fd.z[fd.outlier]
        assert np.all((zo[:, 0] >= 0) & (zo[:, 0] <= 2 * cm.cx) & (zo[:, 1] >= 0) & (zo[:, 1] <= zo[:, 0])
                      & (zo[:, 2] >= 0) & (zo[:, 2] <= 2 * cm.cy))
    mono = build_vo_room(VoRoomConfig(camera="mono", duration_s=3.0, outlier_fraction=0.2), 0, 0)
    zo = np.concatenate([f.z[f.outlier] for f in mono.frames])
    assert len(zo) and np.abs(zo).max() <= np.tan(np.radians(22.5))


def test_vo_front_end_gate_counts_rejections_and_keeps_outliers_out():
    ds = build_vo_room(VoRoomConfig(camera="stereo", duration_s=6.0, outlier_fraction=0.05), 0, 0)
    backend = SmootherVoBackend(Variant.FEJ, ds.camera_model, False, 10, robust="huber")
    seen = []
    step = backend.step

    def spy(k, pose_key, guess, new_landmarks, measurements):
        seen.append((k, [(m.pose_key, m.landmark_key, tuple(m.z)) for m in measurements if hasattr(m, "landmark_key")]))
        return step(k, pose_key, guess, new_landmarks, measurements)

    backend.step = spy
    rec = run_vo(ds, backend, FrontEndParams(gate_prob=0.999))
    n_out = sum(int(f.outlier.sum()) for f in ds.frames)
    assert rec.extras["rejected_gate"] >= 0.8 * n_out and rec.extras["rejected_gate"] > 0
    outlier_z = {tuple(z) for f in ds.frames for z in f.z[f.outlier]}
    accepted = [z for _, ms in seen for *_, z in ms]
    assert sum(z in outlier_z for z in accepted) <= 0.05 * n_out  # only outliers that happen to fall near the truth
    vision = [f for f in backend.smoother.factors if isinstance(f, gtsam.GenericStereoFactor3D)]
    assert vision and all(isinstance(f.noiseModel(), gtsam.noiseModel.Robust) for f in vision)
    # gate off: the same run has no gate rejections (the counter is reported either way)
    ds0 = build_vo_room(VoRoomConfig(camera="stereo", duration_s=2.0), 0, 0)
    rec0 = run_vo(ds0, SmootherVoBackend(Variant.FEJ, ds0.camera_model, False, 10))
    assert int(rec0.extras["rejected_gate"]) == 0
