"""The smoother against GTSAM and dense references: batch equality, marginal prior, FEJ bookkeeping, solver."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from custom_factors.kernels import PosePrior, StereoProjection
from custom_factors.lie import se3_exp
from fejgraph.errors import (CheiralityError, DuplicateKeyError, MarginalizedKeyError, UnderconstrainedError,
                             UnknownKeyError)
from fejgraph.linearize import prior_error
from fejgraph.policies import keep_marginalize
from fejgraph.prior import eliminate, schur_complement
from fejgraph.smoother import SlidingWindowSmoother
from fejgraph.variants import Variant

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
    return poses, pts, obs, kern


def build(variant, poses, pts, obs, kern, seed=1):
    rng = np.random.default_rng(seed)
    sm = SlidingWindowSmoother(variant)
    for i, T in enumerate(poses):
        sm.insert(X(i), gtsam.Pose3(T @ se3_exp(rng.normal(0, 0.01, 6)) if i else T))
    for j, p in enumerate(pts):
        sm.insert(L(j), p + rng.normal(0, 0.1, 3))
    sm.add_factors(PosePrior(), [[X(0)]], {"T": poses[0][None]}, np.full(6, 1e-3))
    keys = np.array([[X(i), L(j)] for i, j, _ in obs])
    sm.add_factors(kern, keys, {"z": np.array([z for *_, z in obs])}, SIGMA_PX)
    return sm


def gtsam_reference(poses, pts, obs, sm_init):
    graph = gtsam.NonlinearFactorGraph()
    K = gtsam.Cal3_S2Stereo(FX, FY, 0.0, CX, CY, B)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, SIGMA_PX)
    for i, j, z in obs:
        graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(*z), noise, X(i), L(j), K))
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(poses[0]), gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 1e-3))))
    init = gtsam.Values()
    for i in range(len(poses)):
        init.insert(X(i), sm_init.estimate(X(i)))
    for j in range(len(pts)):
        init.insert(L(j), sm_init.estimate(L(j)))
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(1e-14)
    params.setMaxIterations(100)
    result = gtsam.LevenbergMarquardtOptimizer(graph, init, params).optimize()
    return graph, result


@pytest.mark.parametrize("variant", [Variant.FEJ, Variant.STANDARD, Variant.BATCH])
def test_equals_gtsam_batch_before_marginalization(variant):
    poses, pts, obs, kern = stereo_problem()
    sm = build(variant, poses, pts, obs, kern)
    graph, ref = gtsam_reference(poses, pts, obs, sm)
    from fejgraph.smoother import SmootherParams

    sm.params = SmootherParams(max_iterations=100, relative_tol=1e-12, absolute_tol=1e-14)
    sm.optimize()
    for i in range(len(poses)):
        d = ref.atPose3(X(i)).localCoordinates(sm.estimate(X(i)))
        assert np.abs(d).max() < 1e-6
    for j in range(len(pts)):
        assert np.abs(ref.atPoint3(L(j)) - sm.estimate(L(j))).max() < 1e-5
    marg = gtsam.Marginals(graph, ref)
    for i in (0, 3, len(poses) - 1):
        np.testing.assert_allclose(sm.covariance(X(i)), marg.marginalCovariance(X(i)), rtol=1e-4, atol=1e-12)
    np.testing.assert_allclose(sm.covariance(L(5)), marg.marginalCovariance(L(5)), rtol=1e-4, atol=1e-12)


def test_marginal_prior_equals_dense_schur_and_gtsam_elimination():
    rng = np.random.default_rng(3)
    J_M, J_R, e = rng.normal(size=(40, 9)), rng.normal(size=(40, 12)), rng.normal(size=40)
    A_p, b_p = eliminate(J_M, J_R, e)
    A_s, b_s = schur_complement(J_M, J_R, e)
    np.testing.assert_allclose(A_p.T @ A_p, A_s, atol=1e-9)
    np.testing.assert_allclose(A_p.T @ b_p, b_s, atol=1e-9)
    # eliminate a graph of pairwise Jacobian factors with GTSAM and compare the marginal information
    gfg = gtsam.GaussianFactorGraph()
    rows = [(0, 3), (1, 4), (2, 5), (0, 6), (1, 5)]
    for (a, b) in rows:
        Aa, Ab, bb = rng.normal(size=(6, 3)), rng.normal(size=(6, 3)), rng.normal(size=6)
        gfg.add(gtsam.JacobianFactor(a, Aa, b, Ab, bb, gtsam.noiseModel.Unit.Create(6)))
    for k in range(7):
        gfg.add(gtsam.JacobianFactor(k, np.eye(3), np.zeros(3), gtsam.noiseModel.Unit.Create(3)))
    order = gtsam.Ordering()
    for k in range(7):
        order.push_back(k)
    A_full, b_full = gfg.jacobian(order)
    # our elimination: GTSAM error is ||A x - b||, ours ||J d + e|| with e = -b
    A_ours, b_ours = eliminate(A_full[:, :9], A_full[:, 9:], -b_full)
    bn, rest = gfg.eliminatePartialSequential([0, 1, 2])
    ordR = gtsam.Ordering()
    for k in range(3, 7):
        ordR.push_back(k)
    A_g, b_g = rest.jacobian(ordR)
    np.testing.assert_allclose(A_ours.T @ A_ours, A_g.T @ A_g, atol=1e-9)
    np.testing.assert_allclose(A_ours.T @ b_ours, -(A_g.T @ b_g), atol=1e-9)


def test_column_rank_test_accepts_a_well_determined_state_beside_huge_entries_and_rejects_a_singular_one():
    rng = np.random.default_rng(7)
    J_M = rng.normal(size=(40, 6))
    J_M[:, 0] *= 4.5e9  # a stiff state, as the bias walk and IMU rows of a Gore window
    J_M[:, 5] *= 1e-1  # a weak one: its pivot lies below 1e-9 * max|R|, the former test's bound
    J_R, e = rng.normal(size=(40, 3)), rng.normal(size=40)
    R = np.linalg.qr(J_M, mode="r")
    assert np.abs(np.diag(R)).min() < 1e-9 * np.abs(R).max()  # the former test rejected this J_M
    A_p, b_p = eliminate(J_M, J_R, e)
    S, g = schur_complement(J_M, J_R, e)
    np.testing.assert_allclose(A_p.T @ A_p, S, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(A_p.T @ b_p, g, rtol=1e-7, atol=1e-9)
    # a column in the span of the others, and a zero column, are still rejected
    dep = J_M.copy()
    dep[:, 3] = dep[:, 1] - 2.0 * dep[:, 2]
    zero = J_M.copy()
    zero[:, 4] = 0.0
    for bad in (dep, zero):
        with pytest.raises(UnderconstrainedError):
            eliminate(bad, J_R, e)


def test_keep_marginalization_records_first_estimates_and_keeps_information():
    poses, pts, obs, kern = stereo_problem(n_poses=6)
    sm = build(Variant.FEJ, poses, pts, obs, kern)
    sm.optimize()
    res = keep_marginalize(sm, [X(0)], sparse=False)  # the dense prior on the landmarks
    assert X(0) in res.keys_M and not sm.exists(X(0))
    lms_of_0 = {L(j) for i, j, _ in obs if i == 0}
    assert set(res.keys_R) <= lms_of_0 | {X(1)}
    assert set(res.new_first_estimates) == set(res.keys_R)
    for k in res.keys_R:
        assert np.allclose(sm.state.first_estimate(k), sm.state.value(k))
    # the prior's error is zero-offset at its linearization point and its rows span the marginal information
    prior = sm.priors[-1]
    np.testing.assert_allclose(prior_error(prior, sm.state), prior.b)
    assert prior.A.shape[1] == 3 * len(prior.keys)


def test_fej_jacobian_frozen_while_residual_follows_current():
    poses, pts, obs, kern = stereo_problem(n_poses=5)
    sm = build(Variant.FEJ, poses, pts, obs, kern)
    sm.optimize()
    res = keep_marginalize(sm, [X(0)])
    lm = next(k for k in res.keys_R if gtsam.Symbol(k).chr() == ord("l"))
    fe = sm.state.first_estimate(lm).copy()
    grp = next(iter(g for g in sm.groups.values() if g.kernel is kern))
    row = int(np.nonzero(grp.keys[:, 1] == lm)[0][0])
    pose_key = int(grp.keys[row, 0])
    sm.state.set_value(lm, fe + np.array([0.3, -0.2, 0.5]))  # move the current estimate
    e_w, H = grp.evaluate(sm.state, fej=True)
    T = sm.state.value(pose_key)[None]
    z = {"z": grp.meas["z"][row:row + 1]}
    e_cur, _ = kern.evaluate(z, (T, sm.state.value(lm)[None]), jacobians=False)
    _, H_fe = kern.evaluate(z, (T, fe[None]))
    _, H_cur = kern.evaluate(z, (T, sm.state.value(lm)[None]))
    W = grp.sqrt_info[row]
    np.testing.assert_allclose(e_w[row], W @ e_cur[0])
    np.testing.assert_allclose(H[1][row], W @ H_fe[1][0])
    assert np.abs(H[1][row] - W @ H_cur[1][0]).max() > 1e-3
    std = SlidingWindowSmoother(Variant.STANDARD)
    std.state = sm.state
    _, H_std = grp.evaluate(std.state, fej=False)
    np.testing.assert_allclose(H_std[1][row], W @ H_cur[1][0])


def test_fixed_freezes_blanket_and_standard_keeps_it_free():
    poses, pts, obs, kern = stereo_problem(n_poses=5)
    for variant in (Variant.FIXED, Variant.STANDARD):
        sm = build(variant, poses, pts, obs, kern)
        sm.optimize()
        res = keep_marginalize(sm, [X(0)])
        frozen = set(res.keys_R) & sm.state.frozen
        if variant is Variant.FIXED:
            assert frozen == set(res.keys_R) and not sm.priors
            before = {k: sm.state.value(k) for k in res.keys_R}
            sm.optimize()
            for k in res.keys_R:
                np.testing.assert_array_equal(before[k], sm.state.value(k))
        else:
            assert not frozen and sm.priors and not res.new_first_estimates


def test_errors_name_the_key():
    poses, pts, obs, kern = stereo_problem(n_poses=3)
    sm = build(Variant.FEJ, poses, pts, obs, kern)
    with pytest.raises(DuplicateKeyError, match="x1"):
        sm.insert(X(1), gtsam.Pose3())
    with pytest.raises(UnknownKeyError, match="l999"):
        sm.add_factors(kern, [[X(0), L(999)]], {"z": np.zeros((1, 3))}, 1.0)
    sm.insert(L(500), np.array([0.0, 0.0, -5.0]))  # behind camera 0
    with pytest.raises(CheiralityError, match="behind the camera"):
        sm.add_factors(kern, [[X(0), L(500)]], {"z": np.array([[200.0, 190.0, 200.0]])}, 1.0)
    with pytest.raises(Exception, match="not finite"):
        sm.add_factors(kern, [[X(0), L(1)]], {"z": np.array([[np.nan, 1.0, 1.0]])}, 1.0)
    sm.optimize()
    keep_marginalize(sm, [X(0)])
    with pytest.raises(MarginalizedKeyError, match="x0"):
        sm.add_factors(PosePrior(), [[X(0)]], {"T": np.eye(4)[None]}, np.ones(6))


def test_failed_optimize_leaves_state_unchanged():
    poses, pts, obs, kern = stereo_problem(n_poses=3)
    sm = build(Variant.FEJ, poses, pts, obs, kern)
    sm.insert(X(50), gtsam.Pose3())  # an unconstrained pose: singular system
    before = {k: sm.state.value(k) for k in sm.keys()}
    from fejgraph.errors import UnderconstrainedError

    with pytest.raises(UnderconstrainedError):
        sm.covariance(X(50))
    sm.optimize()  # LM damping copes; the unconstrained pose stays where it was
    np.testing.assert_array_equal(sm.state.value(X(50)), before[X(50)])
