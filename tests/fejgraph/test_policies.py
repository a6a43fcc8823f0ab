"""Marginalization policies (fejgraph.policies on fejgraph.engine.Smoother): marginal priors against a
dense Schur complement of the same factors, which keys each policy freezes, CKLAM with one clone equals
DROP, degeneracies.

The problem: five VINS clones (every second frame of a short simulated flight on the built-in
trajectory), priors on clone 0, ``CombinedImuFactor`` between consecutive clones, and the
monocular observations of every feature seen by at least two clones
(``GenericProjectionFactorCal3_S2`` in normalized coordinates through the camera-IMU extrinsic). The
reference of each policy's prior is written from the policy's definition (DESIGN.md) alone: the
factors it marginalizes, their numerical whitened Jacobians at the estimate, and the dense Schur
complement :func:`schur_complement` (eq. 39-40).
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L

import fejgraph.policies as policies
from custom_factors.imu import ImuKeys, combined_imu_factor, initial_prior_factors
from fejgraph.engine import Smoother
from fejgraph.landmarks import landmark_information, landmark_observers
from fejgraph.policies import Policy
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


# ----------------------------------------------------------------------------- the core

@dataclass
class Window:
    """A core holding the five clones, optimized once, and what the reference needs: the native
    factors and the vision measurements ``(pose, landmark, z)``."""

    core: object
    clones: list
    natives: list
    vision: list


class EngineCore:
    """fejgraph.engine.Smoother with fejgraph.policies_engine, on GTSAM's native factors."""

    name = "engine"
    policies = policies
    landmark_observers = staticmethod(landmark_observers)

    @staticmethod
    def new(variant, ds):
        return Smoother(variant)

    @staticmethod
    def insert(core, key, value):
        v = gtsam.Values()
        v.insert(key, value)
        core.insert(v)

    @staticmethod
    def add(core, natives, vision, ds):
        core.add_factors(natives + [vision_factor(ds, m) for m in vision])

    @staticmethod
    def values(core) -> tuple[gtsam.Values, dict]:
        return gtsam.Values(core.values), dict(core.dims)

    @staticmethod
    def prior(core, res):
        """The new marginal prior's keys, information and gradient ``A^T e`` at the estimate."""
        (slot,) = res.prior_slots
        f = core.factors[slot]
        lin = f.linearize(core.values)
        hf = lin if isinstance(lin, gtsam.HessianFactor) else gtsam.HessianFactor(lin)
        return [int(k) for k in f.keys()], np.asarray(hf.information()), -np.asarray(hf.linearTerm()).ravel()

    @staticmethod
    def prior_point(core, res) -> None:
        return None  # no point of its own: its keys' first estimates (test_which_keys_each_policy_freezes)

    @staticmethod
    def has_first_estimate(core, key) -> bool:
        return core.first.exists(key)


CORES = [EngineCore]


def schur_complement(J_M: np.ndarray, J_R: np.ndarray, e: np.ndarray):
    """Dense reference (eq. 39-40): ``A_p = A_RR - A_RM A_MM^-1 A_MR``, ``b_p = b_R - A_RM A_MM^-1 b_M``,
    with ``A = J^T J`` and ``b = J^T e`` (information and gradient form)."""
    A_MM, A_MR, A_RR = J_M.T @ J_M, J_M.T @ J_R, J_R.T @ J_R
    b_M, b_R = J_M.T @ e, J_R.T @ e
    K = np.linalg.solve(A_MM, np.hstack([A_MR, b_M.reshape(-1, 1)]))
    return A_RR - A_MR.T @ K[:, :-1], b_R - A_MR.T @ K[:, -1]


def vision_factor(ds, m):
    """GTSAM's factor of the measurement ``(pose, landmark, z)`` (the model of ``MonoProjection``)."""
    cam = ds.config
    pose, lm, z = m
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([cam.noise_px / cam.fx, cam.noise_px / cam.fy]))
    return gtsam.GenericProjectionFactorCal3_S2(np.asarray(z, float), noise, pose, lm,
                                                gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0), gtsam.Pose3(cam.T_imu_cam_matrix))


def build(C, ds, variant=Variant.FEJ) -> Window:
    """The window of five clones optimized once on core ``C``, and its factors for the reference."""
    rng = np.random.default_rng(7)
    core = C.new(variant, ds)
    clones = [ImuKeys.at(i) for i in range(len(FRAMES))]
    for i, k in enumerate(FRAMES):
        xi = np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.03, 3)]
        C.insert(core, clones[i].pose, ds.pose3(k).retract(xi))
        C.insert(core, clones[i].vel, ds.v_world[k] + rng.normal(0, 0.02, 3))
        C.insert(core, clones[i].bias, gtsam.imuBias.ConstantBias(rng.normal(0, 0.01, 3), rng.normal(0, 1e-3, 3)))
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
        C.insert(core, L(fid), ds.features_world[fid] + rng.normal(0, 0.05, 3))
        vision += [(clones[i].pose, L(fid), z) for i, z in obs]
    C.add(core, natives, vision, ds)
    core.optimize()
    return Window(core, clones, natives, vision)


# ----------------------------------------------------------------------------- numerical reference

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
    return schur_complement(J[:, :dM], J[:, dM:], e0)


def _policy_factors(ds, policy, clones_M, res, natives, vision):
    """The factors a policy marginalizes, from its definition (DESIGN.md), with CKLAM's copies re-keyed."""
    poses = {c.pose for c in clones_M}
    flat = {k for c in clones_M for k in c}
    marg_lms = set(res.landmarks_marginalized)
    copies = list(vision)  # CKLAM copies x_M's measurements before any landmark is discarded
    vision = [v for v in vision if v[1] not in set(res.landmarks_discarded)]  # removed, not marginalized
    nat = [f for f in natives if flat & {int(k) for k in f.keys()}]
    if policy is Policy.KEEP:
        vis = [v for v in vision if v[0] in poses or v[1] in marg_lms]
    elif policy in (Policy.MARG, Policy.DROP):  # DROP: only the features seen by x_M alone go with it
        vis = [v for v in vision if v[1] in marg_lms]
    else:
        dup = dict(res.duplicates)
        vis = [(p, dup[lm], z) for p, lm, z in copies if p in poses and lm in dup]
        vis += [v for v in vision if v[1] in marg_lms]
    return nat + [vision_factor(ds, m) for m in vis]


def _check_prior(C, ds, w: Window, vals, dims, policy, n, res, marg) -> list[int]:
    """The new prior equals the dense Schur complement of the factors ``policy`` marginalizes; its keys."""
    for lm, d in res.duplicates:
        vals.insert(d, vals.atPoint3(lm))
        dims[d] = 3
    factors = _policy_factors(ds, policy, w.clones[:n], res, w.natives, w.vision)
    keys_M = [k for c in w.clones[:n] for k in c] + [d for _, d in res.duplicates] + list(marg)
    keys, info, grad = C.prior(w.core, res)
    assert set(keys) == {int(k) for f in factors for k in f.keys()} - set(keys_M)
    A_ref, b_ref = dense_reference(vals, dims, keys_M, keys, factors)
    np.testing.assert_allclose(info, A_ref, rtol=1e-4, atol=1e-7 * np.abs(A_ref).max())
    np.testing.assert_allclose(grad, b_ref, rtol=1e-4, atol=1e-7 * np.abs(b_ref).max())
    return keys


CASES = [(Policy.KEEP, 1), (Policy.DROP, 1), (Policy.MARG, 1), (Policy.CKLAM, 2), (Policy.MARG, 2),
         (Policy.DROP, 2)]
CASE_IDS = [f"{p.value}-n{n}" for p, n in CASES]


@pytest.mark.parametrize("C", CORES, ids=[C.name for C in CORES])
@pytest.mark.parametrize("policy,n", CASES, ids=CASE_IDS)
def test_marginal_prior_equals_dense_schur_complement(C, ds, policy, n):
    w = build(C, ds)
    vals, dims = C.values(w.core)
    res = C.policies.marginalize_clones(w.core, policy, [tuple(c) for c in w.clones[:n]])
    assert not res.fallback
    keys = _check_prior(C, ds, w, vals, dims, policy, n, res, res.landmarks_marginalized)
    point = C.prior_point(w.core, res)
    if point is not None:  # its linearization point is the estimate at marginalization (= the first estimates, FEJ)
        assert point.equals(vals.extract(keys), 0.0)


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


@pytest.mark.parametrize("C", CORES, ids=[C.name for C in CORES])
@pytest.mark.parametrize("policy,n", CASES, ids=CASE_IDS)
def test_which_keys_each_policy_freezes(C, ds, policy, n):
    w = build(C, ds)
    res = C.policies.marginalize_clones(w.core, policy, [tuple(c) for c in w.clones[:n]])
    expected = _expected_first_estimates(policy, n, w.clones, w.vision, res)
    assert set(res.new_first_estimates) == expected
    for k in w.core.keys():
        assert C.has_first_estimate(w.core, k) == (k in expected), gtsam.DefaultKeyFormatter(k)
    assert not any(C.has_first_estimate(w.core, c.bias) for c in w.clones[n:])  # biases are never frozen
    if policy is Policy.MARG:  # MARG freezes every clone that saw the marginalized features
        assert {c.pose for c in w.clones[n:]} <= expected
    w2 = build(C, ds, Variant.STANDARD)  # without FEJ nothing is frozen
    res2 = C.policies.marginalize_clones(w2.core, policy, [tuple(c) for c in w2.clones[:n]])
    assert res2.new_first_estimates == () and not any(C.has_first_estimate(w2.core, k) for k in w2.core.keys())


@pytest.mark.parametrize("C", CORES, ids=[C.name for C in CORES])
def test_cklam_with_one_clone_is_drop(C, ds):
    runs = {}
    for policy in (Policy.DROP, Policy.CKLAM):
        w = build(C, ds)
        out = []
        for i in range(3):
            res = C.policies.marginalize_clones(w.core, policy, [tuple(w.clones[i])])
            w.core.optimize()
            out.append((res.keys_R, res.new_first_estimates, res.landmarks_discarded, res.duplicates))
        runs[policy] = (out, C.prior(w.core, res), C.values(w.core)[0])
    (o1, p1, v1), (o2, p2, v2) = runs[Policy.DROP], runs[Policy.CKLAM]
    assert o1 == o2 and o1[0][3] == ()
    assert p1[0] == p2[0]
    np.testing.assert_array_equal(p1[1], p2[1])
    np.testing.assert_array_equal(p1[2], p2[2])
    assert v1.keys() == v2.keys() and v1.equals(v2, 0.0)


@pytest.mark.parametrize("C", CORES, ids=[C.name for C in CORES])
def test_cklam_duplicates_features_seen_twice_and_keeps_the_originals(C, ds):
    w = build(C, ds)
    core, clones = w.core, w.clones
    pair = (clones[0].pose, clones[1].pose)
    obs = C.landmark_observers(core, pair)
    twice = {lm for lm, ps in obs.items() if set(pair) <= ps}
    res = C.policies.marginalize_clones(core, Policy.CKLAM, [tuple(clones[0]), tuple(clones[1])])
    dup_of = dict(res.duplicates)
    assert set(dup_of) | set(res.landmarks_marginalized) == twice
    assert set(dup_of) and all(not core.exists(d) for d in dup_of.values())
    kept = [lm for lm in dup_of if lm not in res.landmarks_discarded]
    assert kept and all(core.exists(lm) for lm in kept)  # the originals keep their other observations
    assert set(C.prior(core, res)[0]) == set(clones[2])  # the prior stays on the next clone
    once = {lm for lm in obs if lm not in twice}
    n_once = sum(1 for p, lm, _ in w.vision if lm in once and p in pair)
    assert res.dropped_measurements >= n_once  # plus the last observations of landmarks left degenerate


@pytest.mark.parametrize("C", CORES, ids=[C.name for C in CORES])
def test_drop_discards_underconstrained_landmarks(C, ds):
    # landmarks seen by clones 0 and 1 only keep one observation once clone 0 is marginalized
    w = build(C, ds)
    core, clones = w.core, w.clones
    obs = C.landmark_observers(core, [clones[0].pose])
    single = {lm for lm, ps in obs.items() if len(ps - {clones[0].pose}) == 1}
    assert single
    res = C.policies.marginalize_clones(core, Policy.DROP, [tuple(clones[0])])
    assert single <= set(res.landmarks_discarded) == set(res.landmarks_removed)
    assert not any(core.exists(lm) for lm in single) and single <= core.marginalized
    core.optimize()
    assert np.all(np.isfinite(core.covariance(clones[1].pose)))


@pytest.mark.parametrize("C", CORES, ids=[C.name for C in CORES])
def test_drop_marginalizes_features_seen_only_by_the_leaving_clones(C, ds):
    w = build(C, ds)
    core, clones = w.core, w.clones
    pair = {clones[0].pose, clones[1].pose}
    obs = C.landmark_observers(core, sorted(pair))
    only = {lm for lm, ps in obs.items() if ps <= pair and len(ps) == 2}
    assert only
    res = C.policies.marginalize_clones(core, Policy.DROP, [tuple(clones[0]), tuple(clones[1])])
    marg = set(res.landmarks_marginalized)
    assert marg and marg <= only and marg | (only & set(res.landmarks_discarded)) == only
    assert set(C.prior(core, res)[0]) == set(clones[2])  # the prior still reaches only the next clone
    assert not (set(obs) - only) & marg


@pytest.mark.parametrize("C", CORES, ids=[C.name for C in CORES])
def test_keep_leaves_landmarks_in_the_prior_and_marginalizes_finished_tracks(C, ds):
    w = build(C, ds)
    core, clones = w.core, w.clones
    obs = C.landmark_observers(core, [clones[0].pose])
    res = C.policies.marginalize_clones(core, "keep", [tuple(clones[0])])
    finished = {lm for lm, ps in obs.items() if ps == {clones[0].pose}}
    assert set(res.landmarks_marginalized) == finished
    assert set(obs) - finished <= set(C.prior(core, res)[0])
    w2 = build(C, ds)  # the pose-only VO helper does the same for a clone given by its keys
    res2 = C.policies.keep_marginalize(w2.core, [w2.clones[0].pose, w2.clones[0].vel, w2.clones[0].bias])
    assert set(res2.keys_R) == set(res.keys_R)


@pytest.mark.parametrize("C", CORES, ids=[C.name for C in CORES])
@pytest.mark.parametrize("policy,n", [(Policy.DROP, 1), (Policy.CKLAM, 1), (Policy.CKLAM, 2)],
                         ids=["drop-n1", "cklam-n1", "cklam-n2"])
def test_ended_tracks_leave_with_the_clone_and_no_landmark_reaches_the_prior(C, ds, policy, n):
    """With ``tracking`` (the newest clone), a landmark of x_M the newest clone does not observe has ended
    its track: it is marginalized with x_M and all its measurements (the prior is the dense Schur
    complement of exactly those factors and reaches the clones that saw it, never a landmark); without
    ``tracking`` it remains and loses x_M's measurements."""
    w = build(C, ds)
    core, clones = w.core, w.clones
    vals, dims = C.values(core)
    newest, poses = clones[-1].pose, {c.pose for c in clones[:n]}
    obs = C.landmark_observers(core, sorted(poses))
    ended = {lm for lm, ps in obs.items() if newest not in ps and not ps <= poses}  # seen by a remaining clone
    only = {lm for lm, ps in obs.items() if ps <= poses}
    assert ended
    res = C.policies.marginalize_clones(core, policy, [tuple(c) for c in clones[:n]], tracking=(newest,))
    marg = set(res.landmarks_marginalized)
    assert ended & marg and marg <= ended | only and not ended & set(dict(res.duplicates))
    assert all(not core.exists(lm) for lm in ended)  # marginalized, or discarded when under-constrained
    keys = _check_prior(C, ds, w, vals, dims, policy, n, res, marg)
    assert not set(keys) & set(obs) and set(keys) > set(clones[n])  # the clones that saw ended tracks
    w2 = build(C, ds)
    res2 = C.policies.marginalize_clones(w2.core, policy, [tuple(c) for c in w2.clones[:n]])
    assert not set(res2.landmarks_marginalized) & ended and set(C.prior(w2.core, res2)[0]) == set(w2.clones[n])


def test_policy_parse():
    assert Policy.parse("CKLAM") is Policy.CKLAM and Policy.parse(Policy.MARG) is Policy.MARG
    with pytest.raises(ValueError, match="choose from keep, drop, marg, cklam"):
        Policy.parse("lock")


def test_engine_landmark_information_is_the_sum_of_the_point_blocks(ds):
    w = build(EngineCore, ds)
    core = w.core
    lms = sorted({lm for _, lm, _ in w.vision})[:5]
    poses = {w.clones[0].pose, w.clones[2].pose}
    for sel in (None, poses):
        info = landmark_information(core, lms, sel)
        for lm in lms:
            ref = np.zeros((3, 3))
            for m in w.vision:
                if m[1] == lm and (sel is None or m[0] in sel):
                    A = vision_factor(ds, m).linearize(core.values).jacobian()[0][:, 6:]
                    ref += A.T @ A
            np.testing.assert_allclose(info[lm], ref, rtol=1e-12, atol=1e-9 * max(1.0, np.abs(ref).max()))


def test_fallback_discards_the_landmarks_and_marginalizes_the_clone_alone(ds, monkeypatch):
    """With the weak-landmark test off, MARG meets a landmark seen once by the leaving clone (a rank-2
    block): the elimination fails, the policy discards x_M's landmarks and marginalizes the clone alone
    (``fallback``)."""
    w = build(EngineCore, ds)
    core, clones = w.core, w.clones
    lonely = L(999_999)
    EngineCore.insert(core, lonely, np.asarray(ds.features_world[0], float) + 0.3)
    z = next(m[2] for m in w.vision if m[0] == clones[0].pose)
    core.add_factors([vision_factor(ds, (clones[0].pose, lonely, z))])
    monkeypatch.setattr(policies, "weak_landmarks", lambda *a, **k: set())
    x_m = set(EngineCore.landmark_observers(core, [clones[0].pose]))
    res = policies.marginalize_clones(core, Policy.MARG, [tuple(clones[0])])
    assert res.fallback and lonely in res.landmarks_discarded and not res.landmarks_marginalized
    assert set(res.landmarks_discarded) == x_m - {lm for lm in x_m if policies.tied(core, lm)}
    assert set(res.keys_M) == set(clones[0]) and not any(core.exists(k) for k in clones[0])
    core.optimize()
    assert np.all(np.isfinite(core.covariance(clones[1].pose)))
