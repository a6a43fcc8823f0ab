"""KEEP with retired poses on the engine (fejgraph.engine.marginalize.retire_and_marginalize).

Against KEEP's elimination on the same seeded stereo sequence: the same estimates and covariances
(the cost minimized over the retired poses is KEEP's), no prior on two landmarks (the Schur path
still eliminates every landmark), the bookkeeping of retired keys, and the refusals.
"""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fejgraph.engine import LMSettings, Smoother
from fejgraph.engine.marginalize import (check_points_determined, keep_retire, linear_rows, retirable,
                                         retired_keys)
from fejgraph.engine.schur import eliminable_keys, schur_layout
from fejgraph.errors import UnderconstrainedError
from fejgraph.policies import keep_marginalize
from fejgraph.variants import Variant

X = gtsam.symbol_shorthand.X
L = gtsam.symbol_shorthand.L
K = gtsam.Cal3_S2Stereo(450.0, 440.0, 0.0, 320.0, 240.0, 0.5)
NOISE = gtsam.noiseModel.Isotropic.Sigma(3, 1.0)
LM = LMSettings(max_iterations=20, relative_error_tol=1e-12, absolute_error_tol=1e-12)


def _sequence(seed=0, n_poses=9, per_pose=24, track=(2, 5)):
    """Poses along x; each pose starts ``per_pose`` landmarks tracked by the next 2-5 poses."""
    rng = np.random.default_rng(seed)
    poses = [gtsam.Pose3(gtsam.Rot3.Ypr(0.02 * k, 0.01, 0.0), gtsam.Point3(0.5 * k, 0.0, 0.0)) for k in range(n_poses)]
    obs = {k: [] for k in range(n_poses)}
    points = {}
    j = 0
    for k in range(n_poses):
        for _ in range(per_pose):
            q = np.array([rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(4, 12)])
            points[j] = poses[k].transformFrom(q)
            for i in range(k, min(n_poses, k + rng.integers(*track, endpoint=True))):
                z = gtsam.StereoCamera(poses[i], K).project(points[j]).vector() + rng.normal(0, 1.0, 3)
                obs[i].append((j, z))
            j += 1
    return poses, points, obs, rng


def _run(retire: bool, variant=Variant.FEJ, window=4, seed=0):
    poses, points, obs, rng = _sequence(seed)
    core = Smoother(variant, LM)
    core.monitor = None
    active, started = [], set()
    out = []
    for k, T in enumerate(poses):
        v = gtsam.Values()
        v.insert(X(k), T.retract(0.02 * rng.standard_normal(6)))
        facs = []
        for j, z in obs[k]:
            if j not in started:
                started.add(j)
                v.insert(L(j), points[j] + 0.05 * rng.standard_normal(3))
            facs.append(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(*z), NOISE, X(k), L(j), K))
        if k == 0:
            facs.append(gtsam.PriorFactorPose3(X(0), T, gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
        core.insert(v)
        core.add_factors(facs)
        active.append(X(k))
        core.optimize()
        if len(active) > window:
            leaving = active.pop(0)
            if not retire or keep_retire(core, [leaving]) is None:
                keep_marginalize(core, [leaving])
            core.optimize()
        out.append((k, np.asarray(core.values.atPose3(X(k)).matrix()), core.covariance(X(k))))
    return core, out


@pytest.mark.parametrize("variant", [Variant.FEJ, Variant.STANDARD])
def test_retired_keep_equals_keep(variant):
    core_r, run_r = _run(True, variant)
    core_d, run_d = _run(False, variant)
    assert retired_keys(core_r), "no pose was retired"
    assert not retired_keys(core_d)
    for (k, Tr, Pr), (_, Td, Pd) in zip(run_r, run_d):
        assert np.abs(Tr - Td).max() < 1e-7, k
        assert np.abs(Pr - Pd).max() < 1e-7 * np.abs(Pd).max(), k
    # KEEP's elimination leaves a prior over several landmarks; the retired window has none
    lm_sets_d = [{k for k in core_d.slot_keys[i] if gtsam.Symbol(k).chr() == ord("l")} for i in core_d.prior_slots]
    assert max(len(s) for s in lm_sets_d) > 1
    for i in core_r.prior_slots:
        assert not any(gtsam.Symbol(k).chr() == ord("l") for k in core_r.slot_keys[i])


def test_retired_window_stays_on_the_schur_path():
    core, _ = _run(True)
    lms = [k for k in core.keys() if gtsam.Symbol(k).chr() == ord("l")]
    assert not core.dense()                      # the runs above solved on the Schur path
    assert set(eliminable_keys(core)) == set(lms)
    assert schur_layout(core) is not None


def test_linear_rows_are_the_fej_linearization():
    poses, points, obs, rng = _sequence(1)
    core = Smoother(Variant.FEJ, LM)
    v = gtsam.Values()
    v.insert(X(0), poses[0])
    v.insert(L(0), points[0] + 0.1)
    core.insert(v)
    z = gtsam.StereoCamera(poses[0], K).project(points[0]).vector() + 1.0
    f = gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(*z), NOISE, X(0), L(0), K)
    (slot,) = core.add_factors([f])
    first = points[0] + np.array([0.2, -0.1, 0.3])
    core.first.insert(L(0), gtsam.Point3(*first))
    (row,) = linear_rows(core, [slot])
    mixed = gtsam.Values(core.values)
    mixed.update(L(0), gtsam.Point3(*first))
    A_m = f.linearize(mixed).augmentedJacobian()[:, :-1]
    b_c = f.linearize(core.values).augmentedJacobian()[:, -1]
    got = row.linearize(core.values).augmentedJacobian()
    assert np.allclose(got[:, :-1], A_m, atol=1e-12) and not np.allclose(A_m, f.linearize(core.values).augmentedJacobian()[:, :-1])
    assert np.allclose(got[:, -1], b_c, atol=1e-12)
    # linear in the landmark: b shifted by A dx
    moved = gtsam.Values(core.values)
    dx = np.array([0.01, 0.02, -0.03])
    moved.update(L(0), gtsam.Point3(*(np.asarray(core.values.atPoint3(L(0))) + dx)))
    assert np.allclose(row.linearize(moved).augmentedJacobian()[:, -1], b_c - A_m[:, 6:] @ dx, atol=1e-12)


def test_refusals_and_degenerate_points():
    core = Smoother(Variant.FIXED, LM)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    core.insert(v)
    assert not retirable(core, [X(0)])
    core = Smoother(Variant.FEJ, LM)
    core.insert(v)
    core.add_factors([gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Constrained.All(6))])
    assert not retirable(core, [X(0)])
    info = np.stack([np.eye(3), np.diag([1.0, 1.0, 0.0])])
    with pytest.raises(UnderconstrainedError, match="l1"):
        check_points_determined(info, [L(0), L(1)])
    check_points_determined(info[:1], [L(0)])


def test_failed_retirement_leaves_the_retired_keys_as_they_were(monkeypatch):
    """retire_and_marginalize is atomic, its registry of retired keys included."""
    import fejgraph.engine.marginalize as marg

    core, _ = _run(retire=True)
    before = retired_keys(core)
    assert before
    keys = sorted(core.dims)
    leaving = min(k for k in keys if gtsam.Symbol(k).chr() == ord("x") and k not in before)

    def fail(*_args, **_kwargs):
        raise UnderconstrainedError("injected", ())

    monkeypatch.setattr(marg, "marginalize_linear_points", fail)
    gone = [k for k in keys if gtsam.Symbol(k).chr() == ord("l")][:1]
    with pytest.raises(UnderconstrainedError, match="injected"):
        marg.retire_and_marginalize(core, [leaving], gone)
    assert retired_keys(core) == before and sorted(core.dims) == keys
