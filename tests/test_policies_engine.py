"""Marginalization policies on the estimator core (fejgraph.policies_engine): marginal priors against a dense
Schur complement of the same factors, which keys each policy freezes, CKLAM with one clone equals DROP,
degeneracies.

The problem: five VINS clones (every second frame of a short simulated flight on the built-in
trajectory), priors on clone 0, ``CombinedImuFactor`` between consecutive clones, and the
monocular observations (``GenericProjectionFactorCal3_S2`` in normalized coordinates through the
camera-IMU extrinsic) of every feature seen by at least two clones. The reference of each policy's
prior is written from the policy's definition (DESIGN.md) alone: the factors it marginalizes, their
numerical whitened Jacobians at the estimate, and the Schur complement (eq. 39-40).
"""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L

from custom_factors.imu import ImuKeys, combined_imu_factor, initial_prior_factors
from fejgraph.engine import Smoother
from fejgraph.landmarks import landmark_information, landmark_observers
from fejgraph.policies_engine import Policy, keep_marginalize, marginalize_clones
from fejgraph.variants import Variant
from sims.trajectory import SplineTrajectory
from sims.vins import VinsSimConfig, build_vins_sim

FRAMES = (0, 2, 4, 6, 8)


@pytest.fixture(scope="module")
def ds():
    traj = SplineTrajectory.builtin(duration_s=3.0)
    return build_vins_sim(traj, VinsSimConfig(duration_s=1.0, min_features=30), map_seed=3, noise_seed=4)


def build(ds, variant=Variant.FEJ):
    """The window of five clones optimized once, and its factors (natives, vision) for the reference."""
    rng = np.random.default_rng(7)
    core = Smoother(variant)
    cam = ds.config
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([cam.noise_px / cam.fx, cam.noise_px / cam.fy]))
    K, body_P_cam = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0), gtsam.Pose3(cam.T_imu_cam_matrix)
    clones = [ImuKeys.at(i) for i in range(len(FRAMES))]
    vals = gtsam.Values()
    for i, k in enumerate(FRAMES):
        xi = np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.03, 3)]
        vals.insert(clones[i].pose, ds.pose3(k).retract(xi))
        vals.insert(clones[i].vel, ds.v_world[k] + rng.normal(0, 0.02, 3))
        vals.insert(clones[i].bias, gtsam.imuBias.ConstantBias(rng.normal(0, 0.01, 3), rng.normal(0, 1e-3, 3)))
    init = ds.init
    natives = initial_prior_factors(clones[0], init.pose3(), init.v_world, init.bias(), init.pose_sigmas(),
                                    init.sigma_vel, init.bias_sigmas())
    for i in range(len(FRAMES) - 1):
        pim = gtsam.PreintegratedCombinedMeasurements(ds.preintegration_params(), gtsam.imuBias.ConstantBias())
        ds.imu.integrate(pim, int(ds.imu_index[FRAMES[i]]), int(ds.imu_index[FRAMES[i + 1]]))
        natives.append(combined_imu_factor(pim, clones[i], clones[i + 1]))
    seen: dict[int, list[tuple[int, np.ndarray]]] = {}
    for i, k in enumerate(FRAMES):
        fr = ds.frames[k]
        for fid, z in zip(fr.feature_ids.tolist(), fr.z):
            seen.setdefault(fid, []).append((i, z))
    vision = []
    for fid, obs in sorted(seen.items()):
        if len(obs) < 2:
            continue
        vals.insert(L(fid), ds.features_world[fid] + rng.normal(0, 0.05, 3))
        vision += [gtsam.GenericProjectionFactorCal3_S2(np.asarray(z, float), noise, clones[i].pose, L(fid), K,
                                                        body_P_cam) for i, z in obs]
    core.insert(vals)
    core.add_factors(natives + vision)
    core.optimize()
    return core, clones, natives, vision


def _errors(factors, values: gtsam.Values) -> np.ndarray:
    return np.concatenate([np.asarray(f.whitenedError(values), float) for f in factors])


def dense_reference(values: gtsam.Values, dims: dict, keys_M, keys_R, factors, h=1e-6):
    """Numerical whitened Jacobians of ``factors`` at ``values`` and their Schur complement (eq. 39-40):
    information ``A_RR - A_RM A_MM^-1 A_MR`` and gradient ``b_R - A_RM A_MM^-1 b_M`` (``b = J^T e``)."""
    e0 = _errors(factors, values)
    cols = []
    for k in list(keys_M) + list(keys_R):
        for j in range(dims[k]):
            dx = np.zeros(dims[k])
            dx[j] = h
            plus, minus = gtsam.VectorValues(), gtsam.VectorValues()
            plus.insert(k, dx)
            minus.insert(k, -dx)
            cols.append((_errors(factors, values.retract(plus)) - _errors(factors, values.retract(minus))) / (2 * h))
    J = np.stack(cols, axis=1)
    dM = sum(dims[k] for k in keys_M)
    JM, JR = J[:, :dM], J[:, dM:]
    K = np.linalg.solve(JM.T @ JM, np.hstack([JM.T @ JR, (JM.T @ e0)[:, None]]))
    return JR.T @ JR - (JM.T @ JR).T @ K[:, :-1], JR.T @ e0 - (JM.T @ JR).T @ K[:, -1]


def _prior(core, res):
    """The new marginal prior's information and gradient ``A^T e`` at the estimate, keys in its order."""
    (slot,) = res.prior_slots
    f = core.factors[slot]
    lin = f.linearize(core.values)
    hf = lin if isinstance(lin, gtsam.HessianFactor) else gtsam.HessianFactor(lin)
    return [int(k) for k in f.keys()], np.asarray(hf.information()), -np.asarray(hf.linearTerm()).ravel()


def _policy_factors(policy, clones_M, res, natives, vision):
    """The factors a policy marginalizes, from its definition (DESIGN.md), with CKLAM's copies re-keyed."""
    poses = {c.pose for c in clones_M}
    flat = {k for c in clones_M for k in c}
    marg_lms = set(res.landmarks_marginalized)
    copies = list(vision)  # CKLAM copies x_M's measurements before any landmark is discarded
    vision = [f for f in vision if f.keys()[1] not in set(res.landmarks_discarded)]
    nat = [f for f in natives if flat & {int(k) for k in f.keys()}]
    if policy in (Policy.MARG, Policy.DROP):
        vis = [f for f in vision if f.keys()[1] in marg_lms]
    elif policy is Policy.KEEP:
        vis = [f for f in vision if f.keys()[0] in poses or f.keys()[1] in marg_lms]
    else:
        dup = dict(res.duplicates)
        vis = [f.rekey([f.keys()[0], dup[f.keys()[1]]]) for f in copies
               if f.keys()[0] in poses and f.keys()[1] in dup]
        vis += [f for f in vision if f.keys()[1] in marg_lms]
    return nat, vis


CASES = [(Policy.KEEP, 1), (Policy.DROP, 1), (Policy.MARG, 1), (Policy.CKLAM, 2), (Policy.MARG, 2),
         (Policy.DROP, 2)]


@pytest.mark.parametrize("policy,n", CASES, ids=[f"{p.value}-n{n}" for p, n in CASES])
def test_marginal_prior_equals_dense_schur_complement(ds, policy, n):
    core, clones, natives, vision = build(ds)
    vals, dims = gtsam.Values(core.values), dict(core.dims)
    res = marginalize_clones(core, policy, [tuple(c) for c in clones[:n]])
    assert not res.fallback
    for lm, d in res.duplicates:
        vals.insert(d, vals.atPoint3(lm))
        dims[d] = 3
    nat, vis = _policy_factors(policy, clones[:n], res, natives, vision)
    keys_M = [k for c in clones[:n] for k in c] + [d for _, d in res.duplicates] + list(res.landmarks_marginalized)
    touched = {int(k) for f in nat + vis for k in f.keys()}
    keys, info, grad = _prior(core, res)
    assert set(keys) == touched - set(keys_M)
    A_ref, b_ref = dense_reference(vals, dims, keys_M, keys, nat + vis)
    scale = np.abs(A_ref).max()
    np.testing.assert_allclose(info, A_ref, rtol=1e-4, atol=1e-7 * scale)
    np.testing.assert_allclose(grad, b_ref, rtol=1e-4, atol=1e-7 * np.abs(b_ref).max())


def _expected_first_estimates(policy, n, clones, vision, res):
    nxt = clones[n]
    base = {nxt.pose, nxt.vel}
    poses = {c.pose for c in clones[:n]}
    if policy is Policy.KEEP:
        return base | {f.keys()[1] for f in vision if f.keys()[0] in poses} - set(res.landmarks_marginalized)
    if policy is Policy.MARG:
        lms = set(res.landmarks_marginalized)
        return base | {f.keys()[0] for f in vision if f.keys()[1] in lms} - poses
    return base  # DROP and CKLAM: only the next clone's pose and velocity


@pytest.mark.parametrize("policy,n", CASES, ids=[f"{p.value}-n{n}" for p, n in CASES])
def test_which_keys_each_policy_freezes(ds, policy, n):
    core, clones, _, vision = build(ds)
    res = marginalize_clones(core, policy, [tuple(c) for c in clones[:n]])
    expected = _expected_first_estimates(policy, n, clones, vision, res)
    assert set(res.new_first_estimates) == expected
    for k in core.keys():
        assert core.first.exists(k) == (k in expected), gtsam.DefaultKeyFormatter(k)
    assert not any(core.first.exists(c.bias) for c in clones[n:])  # biases are never frozen
    if policy is Policy.MARG:  # MARG freezes every clone that saw the marginalized features
        assert {c.pose for c in clones[n:]} <= expected
    core2, clones2, *_ = build(ds, Variant.STANDARD)  # without FEJ nothing is frozen
    res2 = marginalize_clones(core2, policy, [tuple(c) for c in clones2[:n]])
    assert res2.new_first_estimates == () and core2.first.size() == 0


def test_cklam_with_one_clone_is_drop(ds):
    runs = {}
    for policy in (Policy.DROP, Policy.CKLAM):
        core, clones, *_ = build(ds)
        out = []
        for i in range(3):
            res = marginalize_clones(core, policy, [tuple(clones[i])])
            core.optimize()
            out.append((res.keys_R, res.new_first_estimates, res.landmarks_discarded, res.duplicates))
        runs[policy] = (out, _prior(core, res), gtsam.Values(core.values))
    (o1, p1, v1), (o2, p2, v2) = runs[Policy.DROP], runs[Policy.CKLAM]
    assert o1 == o2 and o1[0][3] == ()
    assert p1[0] == p2[0]
    np.testing.assert_array_equal(p1[1], p2[1])
    np.testing.assert_array_equal(p1[2], p2[2])
    assert v1.equals(v2, 0.0)


def test_cklam_duplicates_features_seen_twice_and_keeps_the_originals(ds):
    core, clones, _, vision = build(ds)
    pair = (clones[0].pose, clones[1].pose)
    obs = landmark_observers(core, pair)
    twice = {lm for lm, ps in obs.items() if set(pair) <= ps}
    res = marginalize_clones(core, Policy.CKLAM, [tuple(clones[0]), tuple(clones[1])])
    dup_of = dict(res.duplicates)
    assert set(dup_of) | set(res.landmarks_marginalized) == twice
    assert set(dup_of) and all(not core.exists(d) for d in dup_of.values())
    kept = [lm for lm in dup_of if lm not in res.landmarks_discarded]
    assert kept and all(core.exists(lm) for lm in kept)  # the originals keep their other observations
    assert set(_prior(core, res)[0]) == set(clones[2])  # the prior stays on the next clone
    once = {lm for lm in obs if lm not in twice}
    n_once = sum(1 for f in vision if f.keys()[1] in once and f.keys()[0] in pair)
    assert res.dropped_measurements >= n_once  # plus the last observations of landmarks left degenerate


def test_drop_discards_underconstrained_landmarks(ds):
    # landmarks seen by clones 0 and 1 only keep one observation once clone 0 is marginalized
    core, clones, *_ = build(ds)
    obs = landmark_observers(core, [clones[0].pose])
    single = {lm for lm, ps in obs.items() if len(ps - {clones[0].pose}) == 1}
    assert single
    res = marginalize_clones(core, Policy.DROP, [tuple(clones[0])])
    assert single <= set(res.landmarks_discarded) == set(res.landmarks_removed)
    assert not any(core.exists(lm) for lm in single) and single <= core.marginalized
    core.optimize()
    assert np.all(np.isfinite(core.covariance(clones[1].pose)))


def test_drop_marginalizes_features_seen_only_by_the_leaving_clones(ds):
    core, clones, *_ = build(ds)
    pair = {clones[0].pose, clones[1].pose}
    obs = landmark_observers(core, sorted(pair))
    only = {lm for lm, ps in obs.items() if ps <= pair and len(ps) == 2}
    assert only
    res = marginalize_clones(core, Policy.DROP, [tuple(clones[0]), tuple(clones[1])])
    marg = set(res.landmarks_marginalized)
    assert marg and marg <= only and marg | (only & set(res.landmarks_discarded)) == only
    assert set(_prior(core, res)[0]) == set(clones[2])  # the prior still reaches only the next clone
    assert not (set(obs) - only) & marg


def test_keep_leaves_landmarks_in_the_prior_and_marginalizes_finished_tracks(ds):
    core, clones, *_ = build(ds)
    obs = landmark_observers(core, [clones[0].pose])
    res = marginalize_clones(core, "keep", [tuple(clones[0])])
    finished = {lm for lm, ps in obs.items() if ps == {clones[0].pose}}
    assert set(res.landmarks_marginalized) == finished
    assert set(obs) - finished <= set(_prior(core, res)[0])
    core2, clones2, *_ = build(ds)  # the pose-only VO helper does the same for a clone given by its keys
    res2 = keep_marginalize(core2, [clones2[0].pose, clones2[0].vel, clones2[0].bias])
    assert set(res2.keys_R) == set(res.keys_R)


def test_landmark_information_is_the_sum_of_the_point_blocks(ds):
    core, clones, _, vision = build(ds)
    lms = sorted({f.keys()[1] for f in vision})[:5]
    poses = {clones[0].pose, clones[2].pose}
    for sel in (None, poses):
        info = landmark_information(core, lms, sel)
        for lm in lms:
            ref = np.zeros((3, 3))
            for f in vision:
                if f.keys()[1] == lm and (sel is None or f.keys()[0] in sel):
                    A = f.linearize(core.values).jacobian()[0][:, 6:]
                    ref += A.T @ A
            np.testing.assert_allclose(info[lm], ref, rtol=1e-12, atol=1e-9 * max(1.0, np.abs(ref).max()))


@pytest.mark.parametrize("policy,n", [(Policy.DROP, 1), (Policy.CKLAM, 2)], ids=["drop-n1", "cklam-n2"])
def test_ended_tracks_leave_with_the_clone_and_no_landmark_reaches_the_prior(ds, policy, n):
    """As the kernel policies: with ``tracking``, landmarks of x_M the newest clone does not observe are
    marginalized with x_M (the dense Schur complement of exactly those factors, no landmark in the prior)."""
    core, clones, natives, vision = build(ds)
    vals, dims = gtsam.Values(core.values), dict(core.dims)
    newest, poses = clones[-1].pose, {c.pose for c in clones[:n]}
    obs = landmark_observers(core, sorted(poses))
    ended = {lm for lm, ps in obs.items() if newest not in ps and not ps <= poses}  # seen by a remaining clone
    only = {lm for lm, ps in obs.items() if ps <= poses}
    assert ended
    res = marginalize_clones(core, policy, [tuple(c) for c in clones[:n]], tracking=(newest,))
    marg = set(res.landmarks_marginalized)
    assert ended & marg and marg <= ended | only and all(not core.exists(lm) for lm in ended)
    for lm, d in res.duplicates:
        vals.insert(d, vals.atPoint3(lm))
        dims[d] = 3
    nat, vis = _policy_factors(policy, clones[:n], res, natives, vision)
    keys_M = [k for c in clones[:n] for k in c] + [d for _, d in res.duplicates] + list(marg)
    keys, info, grad = _prior(core, res)
    assert set(keys) == {int(k) for f in nat + vis for k in f.keys()} - set(keys_M)
    assert not set(keys) & set(obs) and set(keys) > set(clones[n])
    A_ref, b_ref = dense_reference(vals, dims, keys_M, keys, nat + vis)
    np.testing.assert_allclose(info, A_ref, rtol=1e-4, atol=1e-7 * np.abs(A_ref).max())
    np.testing.assert_allclose(grad, b_ref, rtol=1e-4, atol=1e-7 * np.abs(b_ref).max())
