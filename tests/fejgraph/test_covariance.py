"""Covariance recovery on the estimator core (fejgraph.covariance): the square-root elimination equals GTSAM's
Marginals where both work; each recovery step is taken only when the one before fails; the window is left
as it was; a landmark seen once whose huge information hides its null direction is what step 3 ignores."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from fejgraph.covariance import covariance_by_elimination, recover_covariance
from fejgraph.engine import Smoother
from fejgraph.errors import UnderconstrainedError
from fejgraph.landmarks import landmark_information
from fejgraph.policies import keep_marginalize, weak_landmarks
from fejgraph.variants import Variant

K_STEREO = gtsam.Cal3_S2Stereo(400.0, 400.0, 0.0, 320.0, 240.0, 0.2)
K_UNIT = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)


def stereo_window(n_poses=6, n_points=40, seed=0) -> Smoother:
    """A FEJ window of stereo poses on a line after one KEEP marginalization (it has a marginal prior)."""
    rng = np.random.default_rng(seed)
    core = Smoother(Variant.FEJ)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 1.0)
    truth = [gtsam.Pose3(gtsam.Rot3(), np.array([0.3 * i, 0.0, 0.0])) for i in range(n_poses)]
    pts = np.c_[rng.uniform(-2, 3, n_points), rng.uniform(-1, 1, n_points), rng.uniform(4, 8, n_points)]
    vals = gtsam.Values()
    factors = [gtsam.PriorFactorPose3(X(0), truth[0], gtsam.noiseModel.Isotropic.Sigma(6, 1e-3))]
    for i, T in enumerate(truth):
        vals.insert(X(i), T.retract(rng.normal(0, 0.01, 6)))
        cam = gtsam.StereoCamera(T, K_STEREO)
        for j, p in enumerate(pts):
            z = cam.project(p)
            factors.append(gtsam.GenericStereoFactor3D(
                gtsam.StereoPoint2(z.uL() + rng.normal(), z.uR() + rng.normal(), z.v() + rng.normal()),
                noise, X(i), L(j), K_STEREO))
    for j, p in enumerate(pts):
        vals.insert(L(j), p + rng.normal(0, 0.05, 3))
    core.insert(vals)
    core.add_factors(factors)
    core.optimize()
    keep_marginalize(core, [X(0)])
    core.optimize()
    assert core.prior_slots and core.first.size()
    return core


def add_near_landmark(core, key=L(98)) -> int:
    """A point 1e-4 m in front of x1, seen once: information rank 2 of 3 with eigenvalues ~1e14."""
    T = core.values.atPose3(X(1))
    v = gtsam.Values()
    v.insert(key, T.transformFrom(np.array([1e-5, 2e-5, 1e-4])))
    core.insert(v)
    core.add_factors([gtsam.GenericProjectionFactorCal3_S2(np.array([0.1, 0.2]), gtsam.noiseModel.Isotropic.Sigma(2, 1e-3),
                                                           X(1), key, K_UNIT)])
    return key


def _refuse(key):
    raise UnderconstrainedError("Marginals refused (forced)", (key,))


def _state(core):
    return gtsam.Values(core.values), gtsam.Values(core.first), list(core.factors), set(core.marginalized)


def _assert_unchanged(core, before):
    vals, first, factors, marg = before
    assert core.values.equals(vals, 0.0) and core.first.equals(first, 0.0)
    assert all(a is b for a, b in zip(core.factors, factors)) and len(core.factors) == len(factors)
    assert core.marginalized == marg


@pytest.mark.parametrize("key", [X(1), X(5), L(3)])
def test_square_root_elimination_equals_gtsam_marginals(key):
    core = stereo_window()
    before = _state(core)
    C = covariance_by_elimination(core, key)
    np.testing.assert_allclose(C, core.covariance(key), rtol=1e-7, atol=1e-14)
    _assert_unchanged(core, before)


def test_each_step_only_when_the_one_before_fails(monkeypatch):
    core = stereo_window()
    C1, how = recover_covariance(core, X(5))
    assert how.step == 1 and how.landmarks_ignored == 0

    monkeypatch.setattr(core, "covariance", _refuse)
    C2, how = recover_covariance(core, X(5))
    assert how.step == 2
    np.testing.assert_allclose(C2, C1, rtol=1e-7, atol=1e-14)


def test_step_three_ignores_only_the_rank_deficient_landmark(monkeypatch):
    core = stereo_window()
    C_without = core.covariance(X(5))
    near = add_near_landmark(core)
    w = np.linalg.eigvalsh(landmark_information(core, [near])[near])
    assert w[-1] > 1e12 and w[0] < 1e-12 * w[-1]
    with pytest.raises(UnderconstrainedError):
        covariance_by_elimination(core, X(5))
    monkeypatch.setattr(core, "covariance", _refuse)
    before = _state(core)
    C, how = recover_covariance(core, X(5))
    assert how.step == 3 and how.landmarks_ignored == 1
    np.testing.assert_allclose(C, C_without, rtol=1e-6, atol=1e-14)
    _assert_unchanged(core, before)
    assert core.exists(near)


def test_rank_rtol_flags_the_landmark_seen_once_and_no_well_observed_one():
    core = stereo_window()
    near = add_near_landmark(core)
    assert near in weak_landmarks(core, [near], 100.0, rank_rtol=1e-12)
    well = [L(j) for j in range(5) if core.exists(L(j))]
    assert well and not weak_landmarks(core, well, 100.0, rank_rtol=1e-12)


def test_the_drop_in_recovers_covariances_the_same_way(monkeypatch):
    from fejgraph.fixed_lag import FixedLagSmoother
    sm = FixedLagSmoother(2.5)
    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.1)
    for i in range(6):
        graph, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
        T = gtsam.Pose3(gtsam.Rot3.Rz(0.1 * i), np.array([0.5 * i, 0.0, 0.0]))
        vals.insert(X(i), T)
        if i == 0:
            graph.push_back(gtsam.PriorFactorPose3(X(0), T, noise))
        else:
            graph.push_back(gtsam.BetweenFactorPose3(X(i - 1), X(i), gtsam.Pose3(gtsam.Rot3.Rz(0.1), np.array([0.5, 0, 0])), noise))
        sm.update(graph, vals, {X(i): float(i)})
    assert sm.core.prior_slots
    C1 = sm.marginalCovariance(X(5))
    assert sm.covariance_recoveries == {1: 1}
    monkeypatch.setattr(sm.core, "covariance", _refuse)
    C2 = sm.marginalCovariance(X(5))
    assert sm.covariance_recoveries == {1: 1, 2: 1}
    np.testing.assert_allclose(C2, C1, rtol=1e-7, atol=1e-14)
