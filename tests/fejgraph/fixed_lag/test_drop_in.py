"""fejgraph.FixedLagSmoother: GTSAM's call pattern, equality with GTSAM's batch smoother before
marginalization, FEJ after it, the user's factors kept as they are, value types, errors."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from fejgraph.engine import LMSettings
from fejgraph.errors import DuplicateKeyError, MarginalizedKeyError, UnknownKeyError
from fejgraph.fixed_lag import FixedLagSmoother, FixedLagSmootherResult
from fejgraph.gtsam_smoothers import batch_fixed_lag_covariance, smoother_graph
from fejgraph.variants import Variant

K_STEREO = gtsam.Cal3_S2Stereo(500.0, 480.0, 0.0, 200.0, 190.0, 0.2)
K_MONO = gtsam.Cal3_S2(450.0, 460.0, 0.5, 210.0, 200.0)     # skewed: the exact affine conversion
NOISE_STEREO = gtsam.noiseModel.Isotropic.Sigma(3, 1.0)
NOISE_MONO = gtsam.noiseModel.Gaussian.Covariance(np.array([[2.0, 0.3], [0.3, 1.0]]))
NOISE_ODOM = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01, 0.01, 0.01, 0.05, 0.05, 0.05]))
NOISE_PRIOR = gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)


def tight_lm() -> gtsam.LevenbergMarquardtParams:
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(100)
    lm.setRelativeErrorTol(1e-14)
    lm.setAbsoluteErrorTol(1e-14)
    return lm


def true_pose(i: int) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3.RzRyRx(0.01 * i, -0.02 * i, 0.04 * i), np.array([0.35 * i, 0.02 * i, 0.0]))


def vo_steps(n_poses=6, n_points=50, seed=0, mono=True, body_P_sensor=None, robust_every=0):
    """Per step (factors, values, stamps): stereo (+ mono, skewed) observations, odometry, a prior.

    Cameras step along x looking down +z at points 5-9 m away; a point enters at its first
    view and is re-stamped whenever observed (GTSAM's rule for landmarks in use).
    """
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-2, 4, n_points), rng.uniform(-1.5, 1.5, n_points), rng.uniform(5, 9, n_points)])
    seen: set[int] = set()
    out = []
    for i in range(n_poses):
        P = true_pose(i)
        g, v, ts = gtsam.NonlinearFactorGraph(), gtsam.Values(), {X(i): float(i)}
        v.insert(X(i), P.retract(rng.normal(0, 0.01, 6)))
        if i == 0:
            g.add(gtsam.PriorFactorPose3(X(0), P, NOISE_PRIOR))
        else:
            z = true_pose(i - 1).between(P).retract(rng.normal(0, 0.005, 6))
            g.add(gtsam.BetweenFactorPose3(X(i - 1), X(i), z, NOISE_ODOM))
        cam_pose = P if body_P_sensor is None else P.compose(body_P_sensor)
        stereo = gtsam.StereoCamera(cam_pose, K_STEREO)
        mono_cam = gtsam.PinholeCameraCal3_S2(P, K_MONO)
        for j, p in enumerate(pts):
            p_cam = cam_pose.transformTo(p)
            if abs(p_cam[0] / p_cam[2]) > 0.5 or abs(p_cam[1] / p_cam[2]) > 0.4:
                continue
            z = stereo.project(p).vector() + rng.normal(0, 1.0, 3)
            noise = NOISE_STEREO
            if robust_every and j % robust_every == 0:
                noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), NOISE_STEREO)
            args = (gtsam.StereoPoint2(*z), noise, X(i), L(j), K_STEREO)
            g.add(gtsam.GenericStereoFactor3D(*args) if body_P_sensor is None
                  else gtsam.GenericStereoFactor3D(*args, body_P_sensor))
            if mono and j % 3 == 0:
                g.add(gtsam.GenericProjectionFactorCal3_S2(mono_cam.project(p) + rng.normal(0, 1.0, 2), NOISE_MONO,
                                                            X(i), L(j), K_MONO))
            if L(j) not in seen:
                seen.add(L(j))
                v.insert(L(j), p + rng.normal(0, 0.05, 3))
            ts[L(j)] = float(i)
        out.append((g, v, ts))
    return out


def run(smoother, steps):
    return [smoother.update(g, v, ts) for g, v, ts in steps]


def max_pose_diff(a: gtsam.Values, b: gtsam.Values, keys) -> float:
    return max(float(np.abs(a.atPose3(k).localCoordinates(b.atPose3(k))).max()) for k in keys)


# ---------------------------------------------------------------------------- conversion
def test_user_factors_are_kept_as_given():
    """Every factor the user passes is the object in getFactors(), in GTSAM's slot order."""
    steps = vo_steps(n_poses=3)
    sm = FixedLagSmoother(100.0, tight_lm())
    run(sm, steps)
    given = [g.at(i) for g, _, _ in steps for i in range(g.size())]
    kept = _slots(sm)
    assert len(kept) == len(given)
    assert all(a.equals(b, 1e-12) and type(a) is type(b) for a, b in zip(kept, given))


def test_body_p_sensor_equals_gtsam():
    """A factor's hidden settings (body_P_sensor) are GTSAM's own: the factor is linearized by GTSAM."""
    bPs = gtsam.Pose3(gtsam.Rot3.Rz(0.02), np.array([0.05, -0.03, 0.01]))
    steps = vo_steps(n_poses=3, mono=False, body_P_sensor=bPs)
    ours, ref = FixedLagSmoother(100.0, tight_lm()), FixedLagSmoother(100.0, tight_lm(), variant="lock")
    run(ours, steps)
    run(ref, steps)
    assert max_pose_diff(ours.calculateEstimate(), ref.calculateEstimate(), [X(i) for i in range(3)]) < 1e-7


def test_robust_native_factors_equal_gtsam():
    steps = vo_steps(n_poses=3, mono=False, robust_every=4)
    ours, ref = FixedLagSmoother(100.0, tight_lm()), FixedLagSmoother(100.0, tight_lm(), variant="lock")
    run(ours, steps)
    run(ref, steps)
    assert sum(isinstance(f, gtsam.NoiseModelFactor) and isinstance(f.noiseModel(), gtsam.noiseModel.Robust)
               for f in _slots(ours)) > 5
    assert ours.core.error() == pytest.approx(ref.smoother.getFactors().error(ours.calculateEstimate()), rel=1e-9)
    assert max_pose_diff(ours.calculateEstimate(), ref.calculateEstimate(), [X(i) for i in range(3)]) < 1e-7


# ---------------------------------------------------------------------------- equality with GTSAM
@pytest.mark.parametrize("variant", [Variant.FEJ, Variant.STANDARD])
def test_equals_gtsam_batch_before_marginalization(variant):
    steps = vo_steps(n_poses=5)
    ours = FixedLagSmoother(100.0, tight_lm(), variant=variant)
    ref = FixedLagSmoother(100.0, tight_lm(), variant=Variant.LOCK_BATCH)
    for g, v, ts in steps:
        r1, r2 = ours.update(g, v, ts), ref.update(g, v, ts)
        assert r1.getError() == pytest.approx(r2.getError(), rel=1e-9)
        keys = sorted(ts)
        a, b = ours.calculateEstimate(keys), ref.calculateEstimate(keys)
        assert a.equals(b, 1e-7)
    poses = [X(i) for i in range(5)]
    assert max_pose_diff(ours.calculateEstimate(), ref.calculateEstimate(), poses) < 1e-8
    assert ours.timestamps() == ref.timestamps()
    for key in (X(0), X(4), L(10)):
        C, C_ref = ours.marginalCovariance(key), batch_fixed_lag_covariance(ref.smoother, key)
        np.testing.assert_allclose(C, C_ref, rtol=1e-6, atol=1e-12 * np.abs(C_ref).max())
    # same factors in the same slots, the same total error
    est = ours.calculateEstimate()
    assert ours.getFactors().size() == ref.getFactors().size()
    assert ours.getFactors().error(est) == pytest.approx(ref.getFactors().error(est), rel=1e-12)


def pose2_steps(n=8):
    rng = np.random.default_rng(3)
    out = []
    for i in range(n):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        v.insert(i, gtsam.Pose2(0.5 * i, 0.1 * np.sin(i), 0.05 * i).retract(rng.normal(0, 0.05, 3)))
        if i == 0:
            g.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.3, 0.3, 0.1]))))
        else:
            for m, s in ((gtsam.Pose2(0.61, -0.08, 0.2), 0.1), (gtsam.Pose2(0.47, 0.03, 0.1), 0.05)):
                g.add(gtsam.BetweenFactorPose2(i - 1, i, m, gtsam.noiseModel.Isotropic.Sigma(3, s)))
        if i >= 2:   # a loop-closure-like factor keeps the problem nonlinear
            g.add(gtsam.BetweenFactorPose2(i - 2, i, gtsam.Pose2(1.0, 0.0, 0.35), gtsam.noiseModel.Isotropic.Sigma(3, 0.2)))
        out.append((g, v, {i: float(i)}))
    return out


def test_pose2_equals_gtsam_before_marginalization():
    """Pose2 keys in GTSAM's own chart: same errors, estimates and covariances."""
    ours, ref = FixedLagSmoother(100.0, tight_lm()), FixedLagSmoother(100.0, tight_lm(), variant="lock")
    for g, v, ts in pose2_steps():
        r1, r2 = ours.update(g, v, ts), ref.update(g, v, ts)
        assert r1.error == pytest.approx(r2.error, rel=1e-9)
    for i in range(8):
        assert ours.calculateEstimatePose2(i).equals(ref.calculateEstimatePose2(i), 1e-8)
    np.testing.assert_allclose(ours.marginalCovariance(7), batch_fixed_lag_covariance(ref.smoother, 7), rtol=1e-7)


def test_other_embedded_types_equal_gtsam():
    """Rot3, Rot2, Point2, Double and a 6-vector next to each other, against GTSAM's batch smoother."""
    n3, n2, n1, n6 = (gtsam.noiseModel.Isotropic.Sigma(d, s) for d, s in ((3, 0.1), (2, 0.2), (1, 0.3), (6, 0.5)))
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    v.insert(1, gtsam.Rot3.RzRyRx(0.1, 0.2, 0.3))
    v.insert(2, gtsam.Rot3.RzRyRx(0.3, -0.1, 0.5))
    v.insert(3, np.array([1.0, 2.0]))
    v.insert(4, np.array([0.5, 1.5]))
    v.insert(5, 3.0)
    v.insert(6, np.arange(6.0))
    g.add(gtsam.PriorFactorRot3(1, gtsam.Rot3(), n3))
    g.add(gtsam.BetweenFactorRot3(1, 2, gtsam.Rot3.RzRyRx(0.2, 0.1, 0.4), n3))
    g.add(gtsam.PriorFactorPoint2(3, np.array([0.0, 1.0]), n2))
    g.add(gtsam.BetweenFactorPoint2(3, 4, np.array([1.0, -1.0]), n2))
    g.add(gtsam.PriorFactorDouble(5, 2.0, n1))
    g.add(gtsam.PriorFactorVector(6, np.ones(6), n6))
    v.insert(7, gtsam.Rot2.fromAngle(0.4))
    v.insert(8, gtsam.Rot2.fromAngle(-0.2))
    g.add(gtsam.PriorFactorRot2(7, gtsam.Rot2.fromAngle(0.1), n1))
    g.add(gtsam.BetweenFactorRot2(7, 8, gtsam.Rot2.fromAngle(0.5), n1))
    ts = {k: 0.0 for k in range(1, 9)}
    ours, ref = FixedLagSmoother(10.0, tight_lm()), FixedLagSmoother(10.0, tight_lm(), variant="lock")
    ours.update(g, v, ts)
    ref.update(g, v, ts)
    assert ours.calculateEstimate().equals(ref.calculateEstimate(), 1e-8)
    assert ours.calculateEstimateRot3(2).equals(ref.calculateEstimateRot3(2), 1e-8)
    assert ours.calculateEstimateDouble(5) == pytest.approx(ref.calculateEstimateDouble(5), abs=1e-9)
    np.testing.assert_allclose(ours.calculateEstimatePoint2(4), ref.calculateEstimatePoint2(4), atol=1e-9)
    assert ours.calculateEstimateRot2(8).equals(ref.calculateEstimateRot2(8), 1e-8)
    for k in (2, 4, 5, 6, 8):
        np.testing.assert_allclose(ours.marginalCovariance(k), batch_fixed_lag_covariance(ref.smoother, k),
                                   rtol=1e-7, atol=1e-12)


# ---------------------------------------------------------------------------- FEJ semantics
def _subset(values: gtsam.Values, keys) -> gtsam.Values:
    out = gtsam.Values()
    for k in keys:
        out.insert(k, values.atPose3(k) if gtsam.Symbol(k).chr() == ord("x") else values.atPoint3(k))
    return out


def test_fej_keeps_jacobians_at_first_estimates():
    """Keys in a marginal prior's blanket keep their first estimates while their estimates move;
    every Jacobian touching them is evaluated there, the residual at the estimate (STANDARD:
    both at the estimate)."""
    steps = vo_steps(n_poses=6, mono=False, seed=4)
    fej, std = FixedLagSmoother(2.5, tight_lm()), FixedLagSmoother(2.5, tight_lm(), variant="standard")
    recorded: dict[int, tuple[int, gtsam.Values]] = {}     # landmark -> (step, first estimate)
    for k, (g, v, ts) in enumerate(steps):
        r = fej.update(g, v, ts)
        std.update(g, v, ts)
        if r.marginalizedKeys:
            oldest = min(key for key in fej.timestamps() if gtsam.Symbol(key).chr() == ord("x"))
            assert fej.first_estimate(oldest).equals(fej.calculateEstimatePose3(oldest), 1e-12)  # recorded now
            assert r.getLinearVariables() > 1
        for key in fej.timestamps():
            if gtsam.Symbol(key).chr() == ord("l") and key not in recorded and fej.first_estimate(key) is not None:
                recorded[key] = (k, fej.first_estimate(key))
    assert X(0) not in fej.timestamps() and X(2) not in fej.timestamps()    # marginalized by now
    est, lin = fej.calculateEstimate(), fej.getLinearizationPoint()
    assert lin.retract(fej.getDelta()).equals(est, 1e-9)
    newest = X(5)
    graph = smoother_graph(fej)
    # a landmark whose first estimate is older than this step, still seen by the newest pose
    seen_by_newest = {f.keys()[1] for f in _slots(fej) if isinstance(f, gtsam.GenericStereoFactor3D)
                      and f.keys()[0] == newest}
    old = [lk for lk, (k, _) in recorded.items() if k < 5 and lk in fej.timestamps() and lk in seen_by_newest]
    assert old
    lk = max(old, key=lambda key: np.abs(est.atPoint3(key) - recorded[key][1]).max())
    fe = recorded[lk][1]
    np.testing.assert_array_equal(fej.first_estimate(lk), fe)                 # never changed
    np.testing.assert_array_equal(lin.atPoint3(lk), fe)
    assert np.abs(est.atPoint3(lk) - fe).max() > 1e-6                         # the estimate moved on
    assert lin.atPose3(newest).equals(est.atPose3(newest), 0.0)               # no first estimate: current
    # the whole window's linear system: information of the Jacobians at the linearization point,
    # linear term of those Jacobians with the residuals at the estimate
    ours = fej.core.linearize()
    order = gtsam.Ordering()
    for k in sorted(fej.timestamps()):
        order.push_back(k)
    H = ours.augmentedHessian(order)
    H_lin, H_est = graph.linearize(lin).augmentedHessian(order), graph.linearize(est).augmentedHessian(order)
    n = H.shape[0] - 1
    np.testing.assert_allclose(H[:n, :n], H_lin[:n, :n], rtol=1e-9, atol=1e-9)
    assert np.abs(H_lin[:n, :n] - H_est[:n, :n]).max() > 1e-6
    expected_g = np.zeros(n)
    for f in (graph.at(i) for i in range(graph.size())):
        A_lin, _ = f.linearize(_subset(lin, f.keys())).jacobian() if isinstance(f, gtsam.NoiseModelFactor) else (None, None)
        if A_lin is None:      # a marginal prior: constant Jacobian, linearized at the estimate
            expected_g += _embed_linear_term(f.linearize(est), order, fej.core.dims, n)
            continue
        _, b_est = f.linearize(_subset(est, f.keys())).jacobian()
        cols = _columns(f.keys(), order, fej.core.dims)
        expected_g[cols] += A_lin.T @ b_est
    np.testing.assert_allclose(H[:n, n], expected_g, rtol=1e-8, atol=1e-8)
    # the information the smoother uses is the factors' at the linearization point
    C = fej.marginalCovariance(newest)
    np.testing.assert_allclose(C, gtsam.Marginals(graph, lin).marginalCovariance(newest), rtol=1e-7, atol=1e-14)
    assert np.abs(C - gtsam.Marginals(graph, est).marginalCovariance(newest)).max() > 1e-6 * np.abs(C).max()
    # STANDARD: the linearization point is the estimate
    assert std.getLinearizationPoint().equals(std.calculateEstimate(), 0.0) and std.first_estimate(lk) is None
    graph_s = smoother_graph(std)
    np.testing.assert_allclose(std.marginalCovariance(newest),
                               gtsam.Marginals(graph_s, std.calculateEstimate()).marginalCovariance(newest), rtol=1e-7)


def _columns(keys, order: gtsam.Ordering, dims: dict) -> np.ndarray:
    offs, o = {}, 0
    for i in range(order.size()):
        offs[order.at(i)] = o
        o += dims[order.at(i)]
    return np.concatenate([np.arange(offs[k], offs[k] + dims[k]) for k in keys])


def _embed_linear_term(gf, order, dims, n) -> np.ndarray:
    g = np.zeros(n)
    g[_columns(gf.keys(), order, dims)] = np.asarray(gtsam.HessianFactor(gf).linearTerm()).ravel()
    return g


def _slots(sm: FixedLagSmoother):
    g = sm.getFactors()
    return [g.at(i) for i in range(g.size())]


def test_get_factors_layout_and_marginal_priors():
    steps = vo_steps(n_poses=5, mono=False, seed=5)
    sm = FixedLagSmoother(1.5)
    for k, (g, v, ts) in enumerate(steps):
        r = sm.update(g, v, ts)
        if r.marginalizedKeys:
            fs = _slots(sm)
            assert all(fs[i] is None or isinstance(fs[i], gtsam.LinearContainerFactor) for i in r.marginalFactorIndices)
            assert any(isinstance(fs[i], gtsam.LinearContainerFactor) for i in r.marginalFactorIndices)
            freed = set(r.deletedFactorIndices) - set(r.marginalFactorIndices)
            assert freed and all(fs[i] is None for i in freed)       # holes, GTSAM's layout
    fs = [f for f in _slots(sm) if f is not None]
    active = set(sm.timestamps())
    assert all(set(f.keys()) <= active for f in fs)
    # the prior's error equals the core's: total graph error at the estimate = core cost / 2
    est = sm.calculateEstimate()
    total = smoother_graph(sm).error(est)
    assert total == pytest.approx(sm.core.error(), rel=1e-9)


def test_factors_to_remove_matches_gtsam():
    steps = vo_steps(n_poses=3, mono=False)
    ours, ref = FixedLagSmoother(100.0, tight_lm()), FixedLagSmoother(100.0, tight_lm(), variant="lock")
    run(ours, steps)
    run(ref, steps)
    drop = [1, 5, 7]    # the same factors in both: slots are filled in the same order
    assert [type(ours.getFactors().at(i)).__name__ for i in drop] == [type(ref.getFactors().at(i)).__name__ for i in drop]
    ours.update(factorsToRemove=drop)
    ref.update(factorsToRemove=drop)
    assert all(ours.getFactors().at(i) is None for i in drop)
    assert max_pose_diff(ours.calculateEstimate(), ref.calculateEstimate(), [X(i) for i in range(3)]) < 1e-7
    with pytest.raises(IndexError, match="10000"):
        ours.update(factorsToRemove=[10000])


# ---------------------------------------------------------------------------- API details
def test_result_and_accessors():
    sm = FixedLagSmoother(2.0)
    r = sm.update(*vo_steps(n_poses=1, mono=False)[0])
    assert isinstance(r, FixedLagSmootherResult)
    assert r.iterations == r.getIterations() >= 1 and r.getIntermediateSteps() >= r.getIterations()
    assert r.error == r.getError() == pytest.approx(smoother_graph(sm).error(sm.calculateEstimate()), rel=1e-9)
    assert r.getNonlinearVariables() == len(sm.timestamps()) and r.getLinearVariables() == 0
    assert isinstance(sm.calculateEstimatePose3(X(0)), gtsam.Pose3)
    assert sm.calculateEstimate(X(0)).equals(sm.calculateEstimatePose3(X(0)), 0.0)
    assert sm.calculateEstimate([X(0), L(3)]).size() == 2
    assert sm.calculateEstimatePoint3(L(3)).shape == (3,) and sm.calculateEstimateVector(L(3)).shape == (3,)
    with pytest.raises(TypeError, match="x0"):
        sm.calculateEstimatePose2(X(0))
    with pytest.raises(UnknownKeyError, match="x9"):
        sm.calculateEstimatePose3(X(9))
    assert isinstance(sm.getOrdering(), gtsam.Ordering) and sm.getOrdering().size() == len(sm.timestamps())
    assert isinstance(sm.getDelta(), gtsam.VectorValues) and isinstance(sm.timestamps(), dict)
    assert sm.smootherLag() == 2.0
    sm.setSmootherLag(3.0)
    assert sm.smootherLag() == 3.0
    assert isinstance(sm.params(), gtsam.LevenbergMarquardtParams)
    update = gtsam.FixedLagSmootherKeyTimestampMap()      # GTSAM's map type works as the stamps
    g, v, ts = vo_steps(n_poses=2, mono=False)[1]
    for k, t in ts.items():
        update[k] = t
    sm.update(g, v, update)
    assert sm.timestamps()[X(1)] == 1.0


def test_params_mapping():
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(7)
    lm.setRelativeErrorTol(1e-3)
    lm.setAbsoluteErrorTol(2e-4)
    lm.setlambdaInitial(1e-3)
    p = LMSettings.from_gtsam(lm)
    assert (p.max_iterations, p.relative_error_tol, p.absolute_error_tol, p.lambda_initial) == (7, 1e-3, 2e-4, 1e-3)
    sm = FixedLagSmoother(1.0, LMSettings(max_iterations=3))
    assert sm.core.lm.max_iterations == 3 and sm.params().getMaxIterations() == 3
    sm = FixedLagSmoother(1.0, gtsam.ISAM2Params())             # IncrementalFixedLagSmoother's signature
    assert isinstance(sm.params(), gtsam.ISAM2Params) and sm.core.lm == LMSettings()
    with pytest.raises(TypeError, match="LevenbergMarquardtParams, gtsam.ISAM2Params or fejgraph.engine.LMSettings"):
        FixedLagSmoother(1.0, params="fast")
    for bad in (float("nan"), -1.0):
        with pytest.raises(ValueError, match="smootherLag"):
            FixedLagSmoother(bad)


# ---------------------------------------------------------------------------- errors
@pytest.fixture(params=[Variant.FEJ, Variant.LOCK_BATCH], ids=lambda v: v.value)
def started(request):
    """A smoother after two steps with lag 0.5: X(0) and the landmarks only it saw are marginalized."""
    sm = FixedLagSmoother(0.5, variant=request.param)
    steps = vo_steps(n_poses=3, mono=False, seed=6)
    run(sm, steps[:2])
    assert X(0) not in sm.timestamps()
    return sm, steps


def _unchanged(sm, before):
    assert sm.timestamps() == before[0] and sm.calculateEstimate().equals(before[1], 0.0)


def test_error_factor_on_key_without_value(started):
    sm, _ = started
    before = (sm.timestamps(), sm.calculateEstimate())
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.BetweenFactorPose3(X(1), X(7), gtsam.Pose3(), NOISE_ODOM))
    with pytest.raises(UnknownKeyError, match="x7"):
        sm.update(g, gtsam.Values(), {})
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(), NOISE_ODOM))
    with pytest.raises(MarginalizedKeyError, match="x0"):
        sm.update(g, gtsam.Values(), {})
    _unchanged(sm, before)


def test_key_without_timestamp_is_kept(started):
    """GTSAM's rule: a key with no timestamp is kept and never marginalized."""
    sm, steps = started
    g, v, ts = steps[2]
    ts = dict(ts)
    del ts[X(2)]
    sm.update(g, v, ts)
    for i in range(3, 6):
        v = gtsam.Values()
        v.insert(X(i), gtsam.Pose3(sm.calculateEstimatePose3(X(2)).matrix()))
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.BetweenFactorPose3(X(i - 1) if i > 3 else X(2), X(i), gtsam.Pose3(), NOISE_ODOM))
        sm.update(g, v, {X(i): float(i)})
    assert X(1) not in sm.timestamps() and X(2) not in sm.timestamps()
    assert isinstance(sm.calculateEstimatePose3(X(2)), gtsam.Pose3)    # still there
    before = (sm.timestamps(), sm.calculateEstimate())
    with pytest.raises(UnknownKeyError, match="x8"):       # a stamp for a key that is nowhere
        sm.update(timestamps={X(8): 3.0})
    _unchanged(sm, before)


def test_error_key_reinserted(started):
    sm, _ = started
    before = (sm.timestamps(), sm.calculateEstimate())
    v = gtsam.Values()
    v.insert(X(1), gtsam.Pose3())
    with pytest.raises(DuplicateKeyError, match="x1"):
        sm.update(gtsam.NonlinearFactorGraph(), v, {X(1): 5.0})
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    with pytest.raises(MarginalizedKeyError, match="x0"):
        sm.update(gtsam.NonlinearFactorGraph(), v, {X(0): 5.0})
    _unchanged(sm, before)


def test_unit3_and_navstate_values_equal_gtsam():
    """Any GTSAM value type, in GTSAM's own chart."""
    ours, ref = FixedLagSmoother(10.0, tight_lm()), FixedLagSmoother(10.0, tight_lm(), variant="lock")
    v = gtsam.Values()
    v.insert(X(0), gtsam.Unit3(np.array([0.1, 0.0, 1.0])))
    v.insert(X(1), gtsam.NavState(gtsam.Rot3.Rz(0.1), np.array([1.0, 2.0, 0.0]), np.array([0.5, 0.0, 0.0])))
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorUnit3(X(0), gtsam.Unit3(np.array([0.0, 0.0, 1.0])), gtsam.noiseModel.Isotropic.Sigma(2, 0.1)))
    g.add(gtsam.PriorFactorNavState(X(1), gtsam.NavState(), gtsam.noiseModel.Isotropic.Sigma(9, 0.1))
          if hasattr(gtsam, "PriorFactorNavState") else
          gtsam.PriorFactorPose3(X(1), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    for sm in (ours, ref):
        sm.update(g, v, {X(0): 0.0, X(1): 0.0})
    assert ours.calculateEstimateUnit3(X(0)).equals(ref.calculateEstimateUnit3(X(0)), 1e-9)
    assert ours.calculateEstimate(X(0)).equals(ref.calculateEstimateUnit3(X(0)), 1e-9)
    np.testing.assert_allclose(ours.marginalCovariance(X(0)), ref.marginalCovariance(X(0)), rtol=1e-6)


def test_constructor_refuses_bad_settings():
    from fejgraph.errors import ConfigError
    for lag in (float("nan"), -1.0, "3", True, None):
        with pytest.raises(ConfigError, match="smootherLag"):
            FixedLagSmoother(lag)
    assert FixedLagSmoother(float("inf")).smootherLag() == float("inf")
    for field, value in (("lambdaInitial", float("nan")), ("lambdaFactor", -2.0), ("MaxIterations", 0),
                         ("lambdaUpperBound", float("inf")), ("RelativeErrorTol", -1e-3)):
        lm = gtsam.LevenbergMarquardtParams()
        getattr(lm, f"set{field}")(value)
        with pytest.raises(ConfigError):
            FixedLagSmoother(1.0, lm)
    with pytest.raises(ConfigError, match="lambda_initial"):
        LMSettings(lambda_initial=float("nan"))
    with pytest.raises(ConfigError, match="max_iterations"):
        LMSettings(max_iterations=-3)
    for n in (0, 1.5, True, "1"):
        with pytest.raises(ConfigError, match="blas_threads"):
            FixedLagSmoother(1.0, blas_threads=n)
    assert FixedLagSmoother(1.0, blas_threads=None) and FixedLagSmoother(1.0, blas_threads=2)
