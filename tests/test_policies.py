"""Marginalization policies (fejgraph.policies): marginal priors against a dense Schur complement
of the same factors, which keys each policy freezes, CKLAM with one clone equals DROP, degeneracies.

The problem: five VINS clones (every second frame of a short simulated flight on the built-in
trajectory), priors on clone 0, ``CombinedImuFactor`` between consecutive clones, and the
monocular observations of every feature seen by at least two clones. The reference of each
policy's prior is written from the policy's definition (DESIGN.md) alone: the factors it
marginalizes, their numerical whitened Jacobians at the linearization point, and
``fejgraph.prior.schur_complement`` (eq. 39-40).
"""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L

from custom_factors.imu import ImuKeys, combined_imu_factor, initial_prior_factors
from custom_factors.kernels import MonoProjection
from fejgraph.policies import Policy, keep_marginalize, landmark_observers, marginalize_clones
from fejgraph.prior import schur_complement
from fejgraph.smoother import SlidingWindowSmoother
from fejgraph.state import BIAS, POSE, to_gtsam
from fejgraph.variants import Variant
from sims.trajectory import SplineTrajectory
from sims.vins import VinsSimConfig, build_vins_sim
from sims.vins_experiment import limit_blas_threads

limit_blas_threads(1)
FRAMES = (0, 2, 4, 6, 8)


@pytest.fixture(scope="module")
def ds():
    traj = SplineTrajectory.builtin(duration_s=3.0)
    return build_vins_sim(traj, VinsSimConfig(duration_s=1.0, min_features=30), map_seed=3, noise_seed=4)


def build(ds, variant=Variant.FEJ, drop_obs=()):
    """The smoother with the five clones optimized once, and the factor lists for the reference."""
    rng = np.random.default_rng(7)
    sm = SlidingWindowSmoother(variant)
    cam = ds.config
    kernel = MonoProjection(cam.T_imu_cam_matrix)
    sigma = np.array([cam.noise_px / cam.fx, cam.noise_px / cam.fy])
    clones = [ImuKeys.at(i) for i in range(len(FRAMES))]
    natives = []
    for i, k in enumerate(FRAMES):
        xi = np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.03, 3)]
        sm.insert(clones[i].pose, ds.pose3(k).retract(xi))
        sm.insert(clones[i].vel, ds.v_world[k] + rng.normal(0, 0.02, 3))
        sm.insert(clones[i].bias, gtsam.imuBias.ConstantBias(rng.normal(0, 0.01, 3), rng.normal(0, 1e-3, 3)))
    init = ds.init
    natives += initial_prior_factors(clones[0], init.pose3(), init.v_world, init.bias(), init.pose_sigmas(),
                                     init.sigma_vel, init.bias_sigmas())
    for i in range(len(FRAMES) - 1):
        pim = gtsam.PreintegratedCombinedMeasurements(ds.preintegration_params(), gtsam.imuBias.ConstantBias())
        ds.imu.integrate(pim, int(ds.imu_index[FRAMES[i]]), int(ds.imu_index[FRAMES[i + 1]]))
        natives.append(combined_imu_factor(pim, clones[i], clones[i + 1]))
    for f in natives:
        sm.add_native_factor(f)
    seen: dict[int, list[tuple[int, np.ndarray]]] = {}
    for i, k in enumerate(FRAMES):
        fr = ds.frames[k]
        for fid, z in zip(fr.feature_ids.tolist(), fr.z):
            seen.setdefault(fid, []).append((i, z))
    vision = []
    for fid, obs in sorted(seen.items()):
        obs = [(i, z) for i, z in obs if (fid, i) not in drop_obs]
        if len(obs) < 2:
            continue
        sm.insert(L(fid), ds.features_world[fid] + rng.normal(0, 0.05, 3))
        vision += [(clones[i].pose, L(fid), z) for i, z in obs]
    keys = np.array([[p, lm] for p, lm, _ in vision], np.int64)
    sm.add_factors(kernel, keys, {"z": np.stack([z for _, _, z in vision])}, sigma)
    sm.optimize()
    return sm, clones, natives, vision, kernel, sigma


# ----------------------------------------------------------------------------- numerical reference

def _retract(kind, x, d):
    if kind == POSE:
        return x @ gtsam.Pose3.Expmap(d).matrix()
    return x + d


def _errors(values: dict, kinds: dict, natives, vision, kernel, sigma) -> np.ndarray:
    out = []
    for f in natives:
        v = gtsam.Values()
        for k in f.keys():
            v.insert(k, to_gtsam(values[k], kinds[k]))
        out.append(np.asarray(f.whitenedError(v), float))
    if vision:
        T = np.stack([values[p] for p, _, _ in vision])
        P = np.stack([values[lm] for _, lm, _ in vision])
        e, _ = kernel.evaluate({"z": np.stack([z for _, _, z in vision])}, (T, P), None, jacobians=False)
        out.append((e / sigma).ravel())
    return np.concatenate(out)


def dense_reference(values, kinds, keys_M, keys_R, natives, vision, kernel, sigma, h=1e-6):
    """Numerical whitened Jacobians of the factors at ``values`` and their Schur complement (eq. 39-40)."""
    e0 = _errors(values, kinds, natives, vision, kernel, sigma)
    cols = []
    for k in list(keys_M) + list(keys_R):
        d = 6 if kinds[k] in (POSE, BIAS) else 3
        for j in range(d):
            dx = np.zeros(d)
            dx[j] = h
            vp, vm = dict(values), dict(values)
            vp[k], vm[k] = _retract(kinds[k], values[k], dx), _retract(kinds[k], values[k], -dx)
            cols.append((_errors(vp, kinds, natives, vision, kernel, sigma)
                         - _errors(vm, kinds, natives, vision, kernel, sigma)) / (2 * h))
    J = np.stack(cols, axis=1)
    dM = sum(6 if kinds[k] in (POSE, BIAS) else 3 for k in keys_M)
    return schur_complement(J[:, :dM], J[:, dM:], e0)


def _snapshot(sm):
    vals = {k: sm.state.value(k) for k in sm.keys()}
    kinds = {k: sm.state.kind(k) for k in sm.keys()}
    return vals, kinds


def _policy_factors(policy, clones_M, res, natives, vision):
    """The factors a policy marginalizes, from its definition (DESIGN.md), with CKLAM's copies re-keyed."""
    poses = {c.pose for c in clones_M}
    flat = {k for c in clones_M for k in c}
    marg_lms = set(res.landmarks_marginalized)
    copies = list(vision)  # CKLAM copies x_M's measurements before any landmark is discarded
    vision = [v for v in vision if v[1] not in set(res.landmarks_discarded)]  # removed, not marginalized
    nat = [f for f in natives if flat & set(int(k) for k in f.keys())]
    if policy is Policy.KEEP:
        vis = [v for v in vision if v[0] in poses or v[1] in marg_lms]
    elif policy is Policy.MARG:
        vis = [v for v in vision if v[1] in marg_lms]
    elif policy is Policy.DROP:  # only the features seen by x_M alone go with it
        vis = [v for v in vision if v[1] in marg_lms]
    else:
        dup = dict(res.duplicates)
        vis = [(p, dup[lm], z) for p, lm, z in copies if p in poses and lm in dup]
        vis += [v for v in vision if v[1] in marg_lms]
    return nat, vis


CASES = [(Policy.KEEP, 1), (Policy.DROP, 1), (Policy.MARG, 1), (Policy.CKLAM, 2), (Policy.MARG, 2),
         (Policy.DROP, 2)]


@pytest.mark.parametrize("policy,n", CASES, ids=[f"{p.value}-n{n}" for p, n in CASES])
def test_marginal_prior_equals_dense_schur_complement(ds, policy, n):
    sm, clones, natives, vision, kernel, sigma = build(ds)
    vals, kinds = _snapshot(sm)
    res = marginalize_clones(sm, policy, [tuple(c) for c in clones[:n]])
    assert not res.fallback
    for lm, d in res.duplicates:
        vals[d], kinds[d] = vals[lm], kinds[lm]
    nat, vis = _policy_factors(policy, clones[:n], res, natives, vision)
    keys_M = [k for c in clones[:n] for k in c] + [d for _, d in res.duplicates] + list(res.landmarks_marginalized)
    touched = {int(k) for f in nat for k in f.keys()} | {k for p, lm, _ in vis for k in (p, lm)}
    prior = sm.priors[-1]
    assert set(prior.keys) == touched - set(keys_M)
    A_ref, b_ref = dense_reference(vals, kinds, keys_M, prior.keys, nat, vis, kernel, sigma)
    scale = np.abs(A_ref).max()
    np.testing.assert_allclose(prior.A.T @ prior.A, A_ref, rtol=1e-4, atol=1e-7 * scale)
    np.testing.assert_allclose(prior.A.T @ prior.b, b_ref, rtol=1e-4, atol=1e-7 * np.abs(b_ref).max())
    # the prior's linearization point is the estimate at marginalization (= the first estimates, FEJ)
    for k in prior.keys:
        np.testing.assert_array_equal(prior.lin_point[k], vals[k])


def _expected_first_estimates(policy, n, clones, vision, res):
    """The keys that get first estimates, from the measurement lists alone (policies' module docstring);
    checks on the way which landmarks leave the state. Only landmarks the policy discarded as
    degenerate (a separate rule, tested on its own) are taken from ``res``."""
    nxt = clones[n]
    base = {nxt.pose, nxt.vel}
    poses = {c.pose for c in clones[:n]}
    F = {lm for p, lm, _ in vision if p in poses}                      # landmarks the marginalized clones see
    seen_after = {lm for p, lm, _ in vision if p not in poses}         # ... and those a remaining clone sees
    gone = set(res.landmarks_marginalized) | set(res.landmarks_discarded)
    if policy is Policy.KEEP:
        assert gone == F - seen_after                                   # KEEP: those no remaining clone sees
        return base | (F & seen_after)
    if policy is Policy.MARG:
        assert gone == F                                                # MARG: all of F
        lms = F - set(res.landmarks_discarded)
        return base | {p for p, lm, _ in vision if lm in lms} - poses
    return base  # DROP and CKLAM: only the next clone's pose and velocity


@pytest.mark.parametrize("policy,n", CASES, ids=[f"{p.value}-n{n}" for p, n in CASES])
def test_which_keys_each_policy_freezes(ds, policy, n):
    sm, clones, _, vision, _, _ = build(ds)
    res = marginalize_clones(sm, policy, [tuple(c) for c in clones[:n]])
    expected = _expected_first_estimates(policy, n, clones, vision, res)
    assert set(res.new_first_estimates) == expected
    for k in sm.keys():
        assert (sm.first_estimate(k) is not None) == (k in expected), gtsam.DefaultKeyFormatter(k)
    assert all(sm.first_estimate(c.bias) is None for c in clones[n:])  # biases are never frozen
    if policy is Policy.MARG:  # MARG freezes every clone that saw the marginalized features
        assert {c.pose for c in clones[n:]} <= expected
    # without FEJ nothing is frozen
    sm2, clones2, *_ = build(ds, Variant.STANDARD)
    res2 = marginalize_clones(sm2, policy, [tuple(c) for c in clones2[:n]])
    assert res2.new_first_estimates == () and all(sm2.first_estimate(k) is None for k in sm2.keys())


def test_cklam_with_one_clone_is_drop(ds):
    runs = {}
    for policy in (Policy.DROP, Policy.CKLAM):
        sm, clones, *_ = build(ds)
        out = []
        for i in range(3):
            res = marginalize_clones(sm, policy, [tuple(clones[i])])
            sm.optimize()
            out.append((res.keys_R, res.new_first_estimates, res.landmarks_discarded, res.duplicates))
        prior = sm.priors[-1]
        runs[policy] = (out, prior.keys, prior.A, prior.b, {k: sm.state.value(k) for k in sm.keys()})
    (o1, k1, A1, b1, v1), (o2, k2, A2, b2, v2) = runs[Policy.DROP], runs[Policy.CKLAM]
    assert o1 == o2 and k1 == k2 and o1[0][3] == ()
    np.testing.assert_array_equal(A1, A2)
    np.testing.assert_array_equal(b1, b2)
    assert v1.keys() == v2.keys()
    for k in v1:
        np.testing.assert_array_equal(v1[k], v2[k])


def test_cklam_duplicates_features_seen_twice_and_keeps_the_originals(ds):
    sm, clones, _, vision, _, _ = build(ds)
    obs = landmark_observers(sm, [clones[0].pose, clones[1].pose])
    twice = {lm for lm, ps in obs.items() if {clones[0].pose, clones[1].pose} <= ps}
    res = marginalize_clones(sm, Policy.CKLAM, [tuple(clones[0]), tuple(clones[1])])
    dup_of = dict(res.duplicates)
    assert set(dup_of) | set(res.landmarks_marginalized) == twice
    assert set(dup_of) and all(not sm.exists(d) for d in dup_of.values())
    kept = [lm for lm in dup_of if lm not in res.landmarks_discarded]
    assert kept and all(sm.exists(lm) for lm in kept)  # the originals keep their other observations
    assert set(sm.priors[-1].keys) == set(clones[2])  # the prior stays on the next clone
    once = {lm for lm, ps in obs.items() if lm not in twice}
    n_once = sum(1 for p, lm, _ in vision if lm in once and p in (clones[0].pose, clones[1].pose))
    assert res.dropped_measurements >= n_once  # plus the last observations of landmarks left degenerate


def test_drop_discards_underconstrained_landmarks(ds):
    # landmarks seen by clones 0 and 1 only keep one observation once clone 0 is marginalized
    sm, clones, *_ = build(ds)
    obs = landmark_observers(sm, [clones[0].pose])
    single = {lm for lm, ps in obs.items() if len(ps - {clones[0].pose}) == 1}
    assert single
    res = marginalize_clones(sm, Policy.DROP, [tuple(clones[0])])
    assert single <= set(res.landmarks_discarded) == set(res.landmarks_removed)
    assert not any(sm.exists(lm) for lm in single)
    sm.optimize()
    assert np.all(np.isfinite(sm.covariance(clones[1].pose)))


def test_drop_marginalizes_features_seen_only_by_the_leaving_clones(ds):
    sm, clones, *_ = build(ds)
    pair = {clones[0].pose, clones[1].pose}
    obs = landmark_observers(sm, sorted(pair))
    only = {lm for lm, ps in obs.items() if ps <= pair and len(ps) == 2}
    assert only
    res = marginalize_clones(sm, Policy.DROP, [tuple(clones[0]), tuple(clones[1])])
    marg = set(res.landmarks_marginalized)
    assert marg and marg <= only and marg | (only & set(res.landmarks_discarded)) == only
    assert set(sm.priors[-1].keys) == set(clones[2])  # the prior still reaches only the next clone
    kept = set(obs) - only
    assert not kept & marg


def test_keep_leaves_landmarks_in_the_prior_and_marginalizes_finished_tracks(ds):
    sm, clones, *_ = build(ds)
    obs = landmark_observers(sm, [clones[0].pose])
    res = marginalize_clones(sm, "keep", [tuple(clones[0])])
    finished = {lm for lm, ps in obs.items() if ps == {clones[0].pose}}
    assert set(res.landmarks_marginalized) == finished
    assert set(obs) - finished <= set(sm.priors[-1].keys)
    # the pose-only VO helper does the same for a clone given by its pose key
    sm2, clones2, *_ = build(ds)
    res2 = keep_marginalize(sm2, [clones2[0].pose, clones2[0].vel, clones2[0].bias])
    assert set(res2.keys_R) == set(res.keys_R)


def test_policy_parse():
    assert Policy.parse("CKLAM") is Policy.CKLAM and Policy.parse(Policy.MARG) is Policy.MARG
    with pytest.raises(ValueError, match="choose from keep, drop, marg, cklam"):
        Policy.parse("lock")


@pytest.mark.parametrize("policy,n", [(Policy.DROP, 1), (Policy.CKLAM, 1), (Policy.CKLAM, 2)],
                         ids=["drop-n1", "cklam-n1", "cklam-n2"])
def test_ended_tracks_leave_with_the_clone_and_no_landmark_reaches_the_prior(ds, policy, n):
    """With ``tracking`` (the newest clone), a landmark of x_M the newest clone does not observe has ended
    its track: it is marginalized with x_M and all its measurements (the prior is the dense Schur
    complement of exactly those factors and reaches the clones that saw it, never a landmark); without
    ``tracking`` it remains and loses x_M's measurements."""
    sm, clones, natives, vision, kernel, sigma = build(ds)
    vals, kinds = _snapshot(sm)
    newest, poses = clones[-1].pose, {c.pose for c in clones[:n]}
    obs = landmark_observers(sm, sorted(poses))
    ended = {lm for lm, ps in obs.items() if newest not in ps and not ps <= poses}  # seen by a remaining clone
    only = {lm for lm, ps in obs.items() if ps <= poses}
    assert ended
    res = marginalize_clones(sm, policy, [tuple(c) for c in clones[:n]], tracking=(newest,))
    marg = set(res.landmarks_marginalized)
    assert ended & marg and marg <= ended | only and not ended & set(dict(res.duplicates))
    assert all(not sm.exists(lm) for lm in ended)  # marginalized, or discarded when under-constrained
    for lm, d in res.duplicates:
        vals[d], kinds[d] = vals[lm], kinds[lm]
    nat, vis = _policy_factors(policy, clones[:n], res, natives, vision)
    keys_M = [k for c in clones[:n] for k in c] + [d for _, d in res.duplicates] + list(marg)
    prior = sm.priors[-1]
    touched = {int(k) for f in nat for k in f.keys()} | {k for p, lm, _ in vis for k in (p, lm)}
    assert set(prior.keys) == touched - set(keys_M)
    assert not set(prior.keys) & set(obs) and set(prior.keys) > set(clones[n])  # clones that saw ended tracks
    A_ref, b_ref = dense_reference(vals, kinds, keys_M, prior.keys, nat, vis, kernel, sigma)
    np.testing.assert_allclose(prior.A.T @ prior.A, A_ref, rtol=1e-4, atol=1e-7 * np.abs(A_ref).max())
    np.testing.assert_allclose(prior.A.T @ prior.b, b_ref, rtol=1e-4, atol=1e-7 * np.abs(b_ref).max())
    sm2, clones2, *_ = build(ds)
    res2 = marginalize_clones(sm2, policy, [tuple(c) for c in clones2[:n]])
    assert not set(res2.landmarks_marginalized) & ended and set(sm2.priors[-1].keys) == set(clones2[n])
