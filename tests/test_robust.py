"""Outliers: robust kernels (fejgraph.robust) against GTSAM's robust noise models, IRLS
with FEJ, the chi-square gate (fejgraph.frontend.gating), the simulator's outlier option and the VO front end's gate."""
from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X
from scipy.stats import chi2

from custom_factors.factors import kernel_factor
from custom_factors.kernels import StereoProjection
from fejgraph.frontend.gating import chi2_threshold, gate, gate_observations, refine_pose
from fejgraph.linearize import FactorGroup
from fejgraph.policies import keep_marginalize
from fejgraph.robust import Cauchy, Huber, robust_kernel
from fejgraph.smoother import SlidingWindowSmoother, SmootherParams
from fejgraph.state import State
from fejgraph.variants import Variant
from sims.vo_room import VoRoomConfig, build_vo_room
from sims.vo_run import FrontEndParams, SmootherVoBackend, run_vo
from test_smoother import CX, CY, FX, FY, B, SIGMA_PX, build, gtsam_reference, stereo_problem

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


def _stereo_group(rng, n, rob):
    kern = StereoProjection(FX, FY, CX, CY, B)
    T = np.stack([gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.normal(0, 0.1, 3)), rng.normal(0, 0.5, 3)).matrix() for _ in range(n)])
    p = np.stack([T[i, :3, :3] @ np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(3, 9)]) + T[i, :3, 3]
                  for i in range(n)])
    z, _ = kern.evaluate({"z": np.zeros((n, 3))}, (T, p), jacobians=False)
    z += rng.normal(0, 1.0, z.shape)
    z[::3] += rng.normal(0, 30.0, z[::3].shape) * np.array([1.0, 0.0, 1.0])  # outliers with positive disparity kept
    st = State()
    for i in range(n):
        st.insert(X(i), gtsam.Pose3(T[i]))
        st.insert(L(i), p[i])
    keys = np.array([[X(i), L(i)] for i in range(n)], np.int64)
    W = np.broadcast_to(np.eye(3) / SIGMA_PX, (n, 3, 3)).copy()
    return kern, st, keys, {"z": z}, W, FactorGroup(kern, keys, {"z": z}, W, robust=rob)


@pytest.mark.parametrize("rob", KINDS, ids=["huber", "cauchy"])
def test_group_irls_equals_gtsam_robust_custom_factor_with_fej(rob):
    """Batched robust evaluation == one GTSAM CustomFactor with a Robust noise model each, with first estimates:
    weight from the residual at the current values, applied to the residual and the mixed-point Jacobian."""
    rng = np.random.default_rng(5)
    kern, st, keys, meas, W, grp = _stereo_group(rng, 9, rob)
    fe_store = {}
    for i in range(0, 9, 2):  # every other factor gets first estimates, then the current values move
        for k in (X(i), L(i)):
            st.record_first_estimate(k)
            fe_store[k] = st.value(k) if k == L(i) else gtsam.Pose3(st.value(k))
        st.set_value(L(i), st.value(L(i)) + rng.normal(0, 0.05, 3))
        st.set_value(X(i), st.value(X(i)) @ gtsam.Pose3.Expmap(rng.normal(0, 0.01, 6)).matrix())
    e_r, H_r = grp.evaluate(st, fej=True)
    noise = gtsam.noiseModel.Robust.Create(rob.gtsam(), gtsam.noiseModel.Isotropic.Sigma(3, SIGMA_PX))
    for i in range(9):
        f = kernel_factor(kern, {"z": meas["z"][i]}, (X(i), L(i)), noise, fe_store)
        vals = st.gtsam_values([X(i), L(i)])
        A, b = f.linearize(vals).jacobian()
        np.testing.assert_allclose(-b, e_r[i], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(A, np.hstack([H_r[0][i], H_r[1][i]]), rtol=1e-8, atol=1e-9 * np.abs(A).max())
        # cost: 2 rho(||e_w||) == 2 x GTSAM's error
        one = grp.select(np.arange(9) == i)
        assert one.cost(st) == pytest.approx(2.0 * f.error(vals), rel=1e-10)
    # Gaussian group (robust=None) is unchanged by the option
    g0 = dataclasses.replace(grp, robust=None)
    e0, _ = g0.evaluate(st, fej=True)
    sw = np.sqrt(rob.weight(np.linalg.norm(e0, axis=1)))
    np.testing.assert_allclose(e_r, sw[:, None] * e0, rtol=1e-12)
    assert g0.cost(st) == pytest.approx(float(np.sum(e0 ** 2)))


def _with_outliers(obs, every=7, shift=(25.0, 0.0, -20.0)):
    return [(i, j, z + np.asarray(shift) if n % every == 0 else z) for n, (i, j, z) in enumerate(obs)]


def test_robust_smoother_equals_gtsam_lm_with_robust_stereo_factors():
    poses, pts, obs, kern = stereo_problem(n_poses=5, n_points=30)
    obs = _with_outliers(obs)
    sm = SlidingWindowSmoother(Variant.FEJ, SmootherParams(max_iterations=100, relative_tol=1e-12, absolute_tol=1e-14))
    ref_sm = build(Variant.FEJ, poses, pts, [], kern)
    for k in ref_sm.keys():
        sm.insert(k, ref_sm.estimate(k))
    sm.add_factors(ref_sm.groups[next(iter(ref_sm.groups))].kernel, [[X(0)]], {"T": poses[0][None]}, np.full(6, 1e-3))
    keys = np.array([[X(i), L(j)] for i, j, _ in obs])
    sm.add_factors(kern, keys, {"z": np.array([z for *_, z in obs])}, SIGMA_PX, robust="huber")
    k = robust_kernel("huber", 3).k
    graph = gtsam.NonlinearFactorGraph()
    K = gtsam.Cal3_S2Stereo(FX, FY, 0.0, CX, CY, B)
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k),
                                           gtsam.noiseModel.Isotropic.Sigma(3, SIGMA_PX))
    for i, j, z in obs:
        graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(*z), noise, X(i), L(j), K))
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(poses[0]), gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 1e-3))))
    init = gtsam.Values()
    for key in sm.keys():
        v = sm.estimate(key)
        init.insert(key, v)
    assert sm._cost() == pytest.approx(2.0 * graph.error(init), rel=1e-9)
    p = gtsam.LevenbergMarquardtParams()
    p.setRelativeErrorTol(1e-12)
    p.setAbsoluteErrorTol(1e-14)
    p.setMaxIterations(100)
    ref = gtsam.LevenbergMarquardtOptimizer(graph, init, p).optimize()
    sm.optimize()
    for i in range(5):
        assert np.abs(ref.atPose3(X(i)).localCoordinates(sm.estimate(X(i)))).max() < 1e-6
    for j in range(30):
        assert np.abs(ref.atPoint3(L(j)) - sm.estimate(L(j))).max() < 1e-5


@pytest.mark.parametrize("robust", ["huber", "cauchy"])
def test_robust_kernel_resists_outliers_and_marginalizes(robust):
    poses, pts, obs, kern = stereo_problem(n_poses=6, n_points=40)
    bad = _with_outliers(obs, every=5)

    def solve(o, rob):
        sm = SlidingWindowSmoother(Variant.FEJ, SmootherParams(max_iterations=30))
        base = build(Variant.FEJ, poses, pts, [], kern)
        for k in base.keys():
            sm.insert(k, base.estimate(k))
        for gid, g in base.groups.items():
            sm.add_factors(g.kernel, g.keys, g.meas, g.sqrt_info)
        sm.add_factors(kern, np.array([[X(i), L(j)] for i, j, _ in o]), {"z": np.array([z for *_, z in o])},
                       SIGMA_PX, robust=rob)
        sm.optimize()
        return sm, max(np.linalg.norm(gtsam.Pose3(poses[i]).localCoordinates(sm.estimate(X(i)))) for i in range(6))

    _, err_clean = solve(obs, None)
    _, err_gauss = solve(bad, None)
    sm, err_rob = solve(bad, robust)
    assert err_rob < 0.3 * err_gauss and err_rob < 3 * err_clean + 1e-3
    assert any(g.robust is not None and len(g) for g in sm.groups.values())
    res = keep_marginalize(sm, [X(0)])  # the robust group marginalizes (select keeps the kernel)
    assert res.prior_rows > 0 and all(g.robust is not None for g in sm.groups.values() if g.kernel is kern)
    sm.optimize()
    C = sm.covariance(X(5))
    assert np.all(np.linalg.eigvalsh(C) > 0)


# ---------------------------------------------------------------------------- gating
def test_gate_is_mahalanobis_with_propagated_covariances():
    rng = np.random.default_rng(2)
    kern, st, keys, meas, W, grp = _stereo_group(rng, 12, None)
    cur = grp.values(st)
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
    assert all(g.robust is not None for g in backend.smoother.groups.values() if g.kernel is backend.vision)
    # gate off: the same run has no gate rejections (the counter is reported either way)
    ds0 = build_vo_room(VoRoomConfig(camera="stereo", duration_s=2.0), 0, 0)
    rec0 = run_vo(ds0, SmootherVoBackend(Variant.FEJ, ds0.camera_model, False, 10))
    assert int(rec0.extras["rejected_gate"]) == 0
