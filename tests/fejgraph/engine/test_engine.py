"""The core (fejgraph.engine.Smoother): FEJ semantics through the bulk linearization for every value
type, Hessian-form (smart) factors, IMU/NavState windows, atomic marginalization, BLAS threads."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, L, V, X

import fejgraph.engine.linearize as lin_mod
from fejgraph import FixedLagSmoother
from fejgraph.engine import Smoother
from fejgraph.errors import InvalidMeasurementError, UnderconstrainedError, UnknownKeyError
from fejgraph.variants import Variant

RNG = np.random.default_rng(7)


def _perturb(value, rng, scale=0.05):
    """``value`` moved along its chart by a random tangent step (any GTSAM type, vectors as arrays)."""
    if isinstance(value, (np.ndarray, float)):
        return np.asarray(value, float) + rng.normal(0, scale, np.shape(value))
    return value.retract(rng.normal(0, scale, value.localCoordinates(value).shape[0]))


# value type -> (constructor of a value near i, prior factor, between factor or None)
TYPES = {
    "Pose2": (lambda i: gtsam.Pose2(0.5 * i, 0.1 * i, 0.2 * i), gtsam.PriorFactorPose2, gtsam.BetweenFactorPose2),
    "Pose3": (lambda i: gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1 * i, 0.05, -0.1 * i), np.array([i, 0.2, 0.1])),
              gtsam.PriorFactorPose3, gtsam.BetweenFactorPose3),
    "Rot2": (lambda i: gtsam.Rot2(0.3 * i), gtsam.PriorFactorRot2, gtsam.BetweenFactorRot2),
    "Rot3": (lambda i: gtsam.Rot3.RzRyRx(0.1, 0.2 * i, -0.1), gtsam.PriorFactorRot3, gtsam.BetweenFactorRot3),
    "Point2": (lambda i: np.array([i, 2.0 - i]), gtsam.PriorFactorPoint2, gtsam.BetweenFactorPoint2),
    "Point3": (lambda i: np.array([i, 1.0, -i]), gtsam.PriorFactorPoint3, gtsam.BetweenFactorPoint3),
    "Unit3": (lambda i: gtsam.Unit3(np.array([0.1 * i, 0.2, 1.0])), gtsam.PriorFactorUnit3, None),
    "NavState": (lambda i: gtsam.NavState(gtsam.Rot3.Rz(0.1 * i), np.array([i, 0.0, 1.0]), np.array([1.0, 0.1, 0.0])),
                 gtsam.PriorFactorNavState, gtsam.BetweenFactorNavState),
    "Vector": (lambda i: np.linspace(0, 1, 9) * (i + 1), gtsam.PriorFactorVector, gtsam.BetweenFactorVector),
}


#: types whose prior and between factors have point-independent Jacobians
LINEAR_TYPES = {"Point2", "Point3", "Vector", "Rot2"}


def _graph_for(type_name, rng):
    make, prior, between = TYPES[type_name]
    values, graph = gtsam.Values(), []
    for i in range(4):
        values.insert(X(i), make(i))
    d = values.dims()[X(0)]
    noise = gtsam.noiseModel.Diagonal.Sigmas(rng.uniform(0.05, 0.3, d))
    for i in range(4):
        graph.append(prior(X(i), _perturb(make(i), rng, 0.2), noise))
        if between is not None and i:
            a, b = make(i - 1), make(i)
            rel = (b - a) if isinstance(a, np.ndarray) else a.between(b)
            graph.append(between(X(i - 1), X(i), _perturb(rel, rng, 0.2), noise))
    return values, graph


def _expected_system(graph, current: gtsam.Values, lp: gtsam.Values, order: gtsam.Ordering, hessian_form=()):
    """FEJ by definition, factor by factor: information of the Jacobians at ``lp``, linear term
    ``A(lp)^T b(current)`` (Hessian-form factors: ``G(lp)``, ``g(current)``)."""
    nfg_lp, nfg_cur = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
    for f in graph:
        nfg_lp.push_back(f)
    H_lp = nfg_lp.linearize(lp).augmentedHessian(order)
    n = H_lp.shape[0] - 1
    g = np.zeros(n)
    offs, o = {}, 0
    for i in range(order.size()):
        offs[order.at(i)] = o
        o += current.dims()[order.at(i)]
    for f in graph:
        cols = np.concatenate([np.arange(offs[k], offs[k] + current.dims()[k]) for k in f.keys()])
        if isinstance(f, gtsam.NoiseModelFactor):
            A_lp, _ = f.linearize(lp).jacobian()
            _, b_cur = f.linearize(current).jacobian()
            g[cols] += A_lp.T @ b_cur
        else:
            g[cols] += np.asarray(gtsam.HessianFactor(f.linearize(current)).linearTerm()).ravel()
    return H_lp[:n, :n], g


def _ordering(keys) -> gtsam.Ordering:
    o = gtsam.Ordering()
    for k in sorted(keys):
        o.push_back(k)
    return o


@pytest.mark.parametrize("bulk", [False, True], ids=["dense", "sparse"])
@pytest.mark.parametrize("type_name", sorted(TYPES))
def test_fej_jacobian_at_first_estimate_residual_at_current(type_name, bulk, monkeypatch):
    """The window's linear system has the Jacobians at the first estimates, the residuals at the estimate."""
    monkeypatch.setattr(lin_mod, "SMALL_GRAPH", -1 if bulk else 10 ** 6)
    rng = np.random.default_rng(sum(map(ord, type_name)))
    values, graph = _graph_for(type_name, rng)
    core = Smoother(Variant.FEJ)
    core.insert(values)
    core.add_factors(graph)
    core.optimize()
    core.record_first_estimates([X(1), X(2)])
    # the estimate moves on; the first estimates stay
    first_before = gtsam.Values(core.first)
    core.values = core.values.retract(_random_delta(core, rng))
    assert core.first.equals(first_before, 0.0)
    lp = core.linearization_point()
    assert not lp.equals(core.values, 1e-6)
    order = _ordering(core.keys())
    H = core.linearize().augmentedHessian(order)
    n = H.shape[0] - 1
    H_exp, g_exp = _expected_system(graph, core.values, lp, order)
    np.testing.assert_allclose(H[:n, :n], H_exp, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(H[:n, n], g_exp, rtol=1e-9, atol=1e-9)
    # on curved types it differs from the system at the estimate (the check can fail); on vector
    # spaces and Rot2 the Jacobians of these factors are constant
    if type_name not in LINEAR_TYPES:
        nfg = gtsam.NonlinearFactorGraph()
        for f in graph:
            nfg.push_back(f)
        assert np.abs(nfg.linearize(core.values).augmentedHessian(order)[:n, :n] - H_exp).max() > 1e-6


def _random_delta(core, rng) -> gtsam.VectorValues:
    d = gtsam.VectorValues()
    for k in core.keys():
        d.insert(k, rng.normal(0, 0.05, core.dims[k]))
    return d


def test_smart_factor_information_at_first_estimates_gradient_at_current():
    K = gtsam.Cal3_S2(500.0, 500.0, 0.0, 320.0, 240.0)
    rng = np.random.default_rng(3)
    values = gtsam.Values()
    poses = [gtsam.Pose3(gtsam.Rot3(), np.array([0.4 * i, 0.0, 0.0])) for i in range(3)]
    for i, P in enumerate(poses):
        values.insert(X(i), P)
    noise = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    graph = [gtsam.PriorFactorPose3(X(0), poses[0], gtsam.noiseModel.Isotropic.Sigma(6, 0.01))]
    for i in range(1, 3):
        graph.append(gtsam.BetweenFactorPose3(X(i - 1), X(i), poses[i - 1].between(poses[i]),
                                              gtsam.noiseModel.Isotropic.Sigma(6, 0.05)))
    for j in range(6):
        p = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 5.0])
        sf = gtsam.SmartProjectionPoseFactorCal3_S2(noise, K)
        for i, P in enumerate(poses):
            sf.add(gtsam.PinholeCameraCal3_S2(P, K).project(p) + rng.normal(0, 1, 2), X(i))
        graph.append(sf)
    core = Smoother(Variant.FEJ)
    core.insert(values)
    core.add_factors(graph)
    core.optimize()
    core.record_first_estimates([X(1)])
    assert sum(1 for i in core.fe_slots if not isinstance(core.factors[i], gtsam.NoiseModelFactor)) == 6
    core.values = core.values.retract(_random_delta(core, rng))
    order = _ordering(core.keys())
    H = core.linearize().augmentedHessian(order)
    n = H.shape[0] - 1
    H_exp, _ = _expected_system(graph, core.values, core.linearization_point(), order)
    np.testing.assert_allclose(H[:n, :n], H_exp, rtol=1e-8, atol=1e-8)
    # The linear term is not compared: GTSAM's smart factors cache their triangulated point between
    # calls (the retriangulation threshold is not settable from Python), so g at a point depends on
    # the call history. The optimizer still converges on it:
    res = core.optimize()
    assert res.error_after < res.error_before


def _imu_steps(n=8, dt=0.1):
    """A NavState-free IMU window: Pose3, velocity (Vector3), bias, ImuFactor between frames."""
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    params.setAccelerometerCovariance(np.eye(3) * 1e-3)
    params.setGyroscopeCovariance(np.eye(3) * 1e-4)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    bias = gtsam.imuBias.ConstantBias()
    steps = []
    for i in range(n):
        g, v, ts = gtsam.NonlinearFactorGraph(), gtsam.Values(), {X(i): i * dt, V(i): i * dt, B(i): i * dt}
        P = gtsam.Pose3(gtsam.Rot3.Rz(0.1 * i), np.array([0.5 * i * dt, 0, 0]))
        v.insert(X(i), P.retract(RNG.normal(0, 0.01, 6)))
        v.insert(V(i), np.array([0.5, 0.0, 0.0]))
        v.insert(B(i), bias)
        if i == 0:
            g.add(gtsam.PriorFactorPose3(X(0), P, gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
            g.add(gtsam.PriorFactorVector(V(0), np.array([0.5, 0, 0]), gtsam.noiseModel.Isotropic.Sigma(3, 1e-2)))
            g.add(gtsam.PriorFactorConstantBias(B(0), bias, gtsam.noiseModel.Isotropic.Sigma(6, 1e-2)))
        else:
            pim = gtsam.PreintegratedImuMeasurements(params, bias)
            for _ in range(10):
                pim.integrateMeasurement(np.array([0.0, 0.0, 9.81]), np.array([0.0, 0.0, 1.0]), dt / 10)
            g.add(gtsam.ImuFactor(X(i - 1), V(i - 1), X(i), V(i), B(i - 1), pim))
            g.add(gtsam.BetweenFactorConstantBias(B(i - 1), B(i), bias, gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
        steps.append((g, v, ts))
    return steps


def test_imu_window_equals_gtsam_before_marginalization_and_keeps_biases_free():
    lm = gtsam.LevenbergMarquardtParams()
    lm.setRelativeErrorTol(1e-12)
    lm.setAbsoluteErrorTol(1e-12)
    ours, ref = FixedLagSmoother(0.35, lm), FixedLagSmoother(0.35, lm, variant="lock")
    marginalized = False
    for g, v, ts in _imu_steps():
        r = ours.update(g, v, ts)
        ref.update(g, v, ts)
        if not marginalized and not r.marginalizedKeys:
            est, est_ref = ours.calculateEstimate(), ref.calculateEstimate()
            for k in ts:
                if gtsam.Symbol(k).chr() == ord("x"):
                    assert est.atPose3(k).equals(est_ref.atPose3(k), 1e-6)
        marginalized = marginalized or bool(r.marginalizedKeys)
    assert marginalized
    keys = ours.timestamps()
    assert any(ours.first_estimate(k) is not None for k in keys if gtsam.Symbol(k).chr() == ord("v"))
    assert all(ours.first_estimate(k) is None for k in keys if gtsam.Symbol(k).chr() == ord("b"))  # biases: never
    C = ours.marginalCovariance(max(k for k in keys if gtsam.Symbol(k).chr() == ord("x")))
    assert C.shape == (6, 6) and np.all(np.linalg.eigvalsh(C) > 0)


def test_navstate_window_runs_and_marginalizes():
    sm = FixedLagSmoother(1.5)
    noise = gtsam.noiseModel.Isotropic.Sigma(9, 0.1)
    prev = gtsam.NavState()
    for i in range(6):
        nav = gtsam.NavState(gtsam.Rot3.Rz(0.1 * i), np.array([float(i), 0, 0]), np.array([1.0, 0, 0]))
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        v.insert(X(i), nav.retract(RNG.normal(0, 0.01, 9)))
        if i == 0:
            g.add(gtsam.PriorFactorNavState(X(0), nav, noise))
        else:
            g.add(gtsam.BetweenFactorNavState(X(i - 1), X(i), prev.between(nav) if hasattr(prev, "between")
                                              else nav, noise))
        prev = nav
        sm.update(g, v, {X(i): float(i)})
    assert X(0) not in sm.timestamps() and isinstance(sm.calculateEstimateNavState(X(5)), gtsam.NavState)
    assert sm.first_estimate(X(4)) is not None
    assert sm.marginalCovariance(X(5)).shape == (9, 9)


@pytest.mark.parametrize("bad", ["measurement", "sigma", "value"])
def test_non_finite_input_is_refused_and_changes_nothing(bad):
    sm = FixedLagSmoother(2.0)
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    sm.update(g, v, {X(0): 0.0})
    before = sm.calculateEstimate()
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    t = np.array([np.nan, 0, 0]) if bad == "measurement" else np.zeros(3)
    sig = np.array([0.1] * 5 + [np.nan if bad == "sigma" else 0.1])
    v.insert(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([np.nan, 0, 0]) if bad == "value" else np.zeros(3)))
    g.add(gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(gtsam.Rot3(), t), gtsam.noiseModel.Diagonal.Sigmas(sig)))
    with pytest.raises(InvalidMeasurementError, match="value of new key x1" if bad == "value" else
                       "BetweenFactorPose3.*x0, x1"):
        sm.update(g, v, {X(1): 1.0})
    assert sm.timestamps() == {X(0): 0.0} and sm.calculateEstimate().equals(before, 0.0)
    assert sm.core.num_factors() == 1


def test_infinite_sigma_is_a_zero_precision_and_accepted():
    """GTSAM's examples use zero precisions (IMUKittiExampleGPS's pose prior): accepted, that direction free."""
    sm = FixedLagSmoother(2.0)
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Precisions(np.array([0, 0, 0, 1, 1, 1.0]))))
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Precisions(np.array([1, 1, 1, 0, 0, 0.0]))))
    sm.update(g, v, {X(0): 0.0})
    assert sm.calculateEstimatePose3(X(0)).equals(gtsam.Pose3(), 1e-9)


def test_underconstrained_marginalization_is_atomic():
    core = Smoother(Variant.FEJ)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose2())
    v.insert(X(1), gtsam.Pose2(1, 0, 0))
    v.insert(L(0), np.array([1.0, 1.0]))
    core.insert(v)
    n = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
    core.add_factors([gtsam.PriorFactorPose2(X(1), gtsam.Pose2(1, 0, 0), n),
                      gtsam.PriorFactorPoint2(L(0), np.array([1.0, 1.0]), gtsam.noiseModel.Isotropic.Sigma(2, 0.1)),
                      gtsam.BearingFactor2D(X(0), L(0), gtsam.Rot2(0.7), gtsam.noiseModel.Isotropic.Sigma(1, 0.1))])
    snap = core.snapshot()
    key_slots = {k: set(v) for k, v in core.key_slots.items()}
    with pytest.raises(UnderconstrainedError, match="x0"):
        core.marginalize([X(0)])          # x0 is seen by one bearing only: its information is singular
    assert core.values.equals(snap["values"], 0.0) and core.first.size() == 0
    assert core.factors == snap["factors"] and core.exists(X(0))
    assert core.key_slots == key_slots    # derived again from the slots' keys


def test_blas_limited_to_one_thread_inside_update():
    from threadpoolctl import threadpool_info
    seen = []

    def err(this, values, H):
        seen.append(max((i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"), default=1))
        if H is not None:
            H[0] = np.eye(3)
        return gtsam.Pose2.Logmap(values.atPose2(this.keys()[0]))

    sm = FixedLagSmoother(1.0)
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    v.insert(X(0), gtsam.Pose2(0.1, 0.2, 0.3))
    g.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, 0.1), [X(0)], err))
    sm.update(g, v, {X(0): 0.0})
    assert seen and max(seen) == 1


def test_dense_system_equals_factor_graph_system():
    """The dense normal equations (small windows) are the factor-graph system's, first-estimate factors
    with all keys at first estimates and with some not, alike."""
    rng = np.random.default_rng(11)
    values, graph = _graph_for("Pose3", rng)
    core = Smoother(Variant.FEJ)
    core.insert(values)
    core.add_factors(graph)
    core.optimize()
    core.record_first_estimates([X(1), X(2)])        # between(x1, x2): all keys FE; between(x0, x1): partly
    all_first = [all(core.first.exists(k) for k in core.slot_keys[i]) for i in core.fe_slots]
    assert any(all_first) and not all(all_first)
    core.values = core.values.retract(_random_delta(core, rng))
    dense = core.system_at(core.values)
    order = gtsam.Ordering()
    for k in dense.keys:
        order.push_back(k)
    H = core.linearize().augmentedHessian(order)
    n = dense.n
    np.testing.assert_allclose(dense.H, H[:n, :n], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(dense.g, H[:n, n], rtol=1e-10, atol=1e-10)


def _marginal_minimum(factors, values: gtsam.Values, first: gtsam.Values, keys_M, dims: dict) -> float:
    """``min over x_M`` of the FEJ quadratic of ``factors`` at ``dx_R = 0``: ``||A(x_bar) dx - b(x)||^2``
    per Jacobian-form factor, a marginal prior's own quadratic at ``values``."""
    mixed = gtsam.Values(values)
    mixed.update(first)
    keys = sorted({int(k) for f in factors for k in f.keys()}, key=lambda k: (k not in keys_M, k))
    off = dict(zip(keys, np.cumsum([0] + [dims[k] for k in keys])[:-1]))
    n = sum(dims[k] for k in keys)
    total = np.zeros((n + 1, n + 1))
    for f in factors:
        cols = np.concatenate([np.arange(off[int(k)], off[int(k)] + dims[int(k)]) for k in f.keys()] + [[n]])
        if isinstance(f, gtsam.LinearContainerFactor):
            aug = f.linearize(values).augmentedInformation()
        else:
            Ab = f.linearize(mixed).augmentedJacobian()
            Ab[:, -1] = f.linearize(values).augmentedJacobian()[:, -1]
            aug = Ab.T @ Ab
        total[np.ix_(cols, cols)] += aug
    dm = sum(dims[k] for k in keys_M)
    G, g, c = total[:dm, :dm], total[:dm, n], total[n, n]
    return 0.5 * float(c - g @ np.linalg.solve(G, g))


@pytest.mark.parametrize("max_keys", [3, -1], ids=["dense", "graph"])
def test_marginal_prior_error_is_the_minimum_of_the_marginalized_cost(max_keys, monkeypatch):
    """A marginal prior's error at its anchor is ``min over x_M`` of the FEJ cost of the factors it
    replaces (Schur complement of the augmented system, constant included), on the dense Schur path
    and GTSAM's partial elimination alike; so it is never negative and the window's error, which
    Levenberg-Marquardt's relative-decrease test reads, is the true cost's."""
    import fejgraph.engine.smoother as smoother_mod
    monkeypatch.setattr(smoother_mod, "SCHUR_MAX_KEYS", max_keys)
    rng = np.random.default_rng(5)
    values, graph = _graph_for("Pose2", rng)
    graph.append(gtsam.BetweenFactorPose2(X(1), X(3), _perturb(gtsam.Pose2(1.0, 0.2, 0.4), rng, 0.2),
                                          gtsam.noiseModel.Isotropic.Sigma(3, 0.2)))
    core = Smoother(Variant.FEJ)
    core.insert(values)
    core.add_factors(graph)
    core.optimize()
    core.marginalize([X(0)])                       # x1 gets its first estimate
    core.values = core.values.retract(_random_delta(core, rng))   # the estimate moves away from it
    touching = [core.factors[i] for i in sorted(core.slots_touching([X(1)]))]
    expected = _marginal_minimum(touching, core.values, core.first, [X(1)], core.dims)
    m = core.marginalize([X(1)])
    assert len(m.prior_slots) == 1 and expected > 1e-3
    prior = core.factors[m.prior_slots[0]]
    assert prior.error(core.values) == pytest.approx(expected, rel=1e-9)


def test_dense_and_graph_solvers_give_the_same_estimates(monkeypatch):
    import fejgraph.engine.smoother as smoother_mod
    steps = _imu_steps(n=7)
    out = []
    for limit in (10 ** 6, -1):                       # dense, then GTSAM's multifrontal elimination
        monkeypatch.setattr(smoother_mod, "DENSE_MAX_DIM", limit)
        monkeypatch.setattr(smoother_mod, "DENSE_NO_SCHUR_MAX_DIM", limit)
        sm = FixedLagSmoother(0.35)
        for g, v, ts in steps:
            sm.update(g, v, ts)
        out.append(sm.calculateEstimate())
    keys = [k for k in out[0].keys() if gtsam.Symbol(k).chr() == ord("x")]
    assert keys and all(out[0].atPose3(k).equals(out[1].atPose3(k), 1e-7) for k in keys)


def test_exact_jacobian_factors_equal_the_fej_quadratic():
    """The QR path's Jacobian-form factors (A at the first estimates, b at the estimate) have the
    information and linear term of the FEJ system."""
    rng = np.random.default_rng(5)
    values, graph = _graph_for("Pose3", rng)
    core = Smoother(Variant.FEJ)
    core.insert(values)
    core.add_factors(graph)
    core.optimize()
    core.record_first_estimates([X(1), X(2)])
    core.values = core.values.retract(_random_delta(core, rng))
    order = _ordering(core.keys())
    H = core.linearize().augmentedHessian(order)
    E = core.linearize_exact().augmentedHessian(order)
    n = H.shape[0] - 1
    np.testing.assert_allclose(E[:n, :n], H[:n, :n], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(E[:n, n], H[:n, n], rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("dense", [True, False], ids=["dense", "graph"])
def test_qr_solver_equals_cholesky_on_a_well_conditioned_window(dense, monkeypatch):
    import fejgraph.engine.smoother as smoother_mod
    monkeypatch.setattr(smoother_mod, "DENSE_MAX_DIM", 10 ** 6 if dense else -1)
    monkeypatch.setattr(smoother_mod, "DENSE_NO_SCHUR_MAX_DIM", 10 ** 6 if dense else -1)
    steps = _imu_steps(n=7)
    out = []
    for solver in ("MULTIFRONTAL_CHOLESKY", "MULTIFRONTAL_QR"):
        lm = gtsam.LevenbergMarquardtParams()
        lm.setLinearSolverType(solver)
        sm = FixedLagSmoother(0.35, lm)
        assert sm.core.lm.qr == (solver == "MULTIFRONTAL_QR")
        for g, v, ts in steps:
            sm.update(g, v, ts)
        out.append(sm)
    chol, qr = out
    assert any(isinstance(f, gtsam.LinearContainerFactor) for f in qr.core.factors if f is not None)
    keys = [k for k in chol.timestamps() if gtsam.Symbol(k).chr() == ord("x")]
    assert all(chol.calculateEstimatePose3(k).equals(qr.calculateEstimatePose3(k), 1e-7) for k in keys)
    C_qr, C_chol = qr.marginalCovariance(keys[-1]), chol.marginalCovariance(keys[-1])
    np.testing.assert_allclose(C_qr, C_chol, rtol=1e-6, atol=1e-9 * np.abs(C_chol).max())


def test_removed_factors_leave_every_graph():
    """After marginalizations and removals, the factor graphs hold exactly the active factors."""
    sm = FixedLagSmoother(0.35)
    for g, v, ts in _imu_steps(n=8):
        sm.update(g, v, ts)
    core = sm.core
    active = {i for i, f in enumerate(core.factors) if f is not None}
    parts = (core._free_g, core._fe_j, core._fe_h)
    held = [{i for i in range(g.size()) if g.at(i) is not None} for g in parts]
    assert set().union(*held) == active and sum(map(len, held)) == len(active)   # each in exactly one
    assert {i for i in range(core._all.size()) if core._all.at(i) is not None} == active


@pytest.mark.parametrize("make, name", [(lambda: gtsam.Pose3(), "Pose3"), (lambda: gtsam.imuBias.ConstantBias(), "ConstantBias"),
                                        (lambda: np.zeros(3), "Vector"), (lambda: gtsam.Pose2(), "Pose2"),
                                        (lambda: gtsam.Rot3(), "Rot3"), (lambda: gtsam.Unit3(), "Unit3"),
                                        (lambda: gtsam.NavState(), "NavState"), (lambda: 1.5, "Double"),
                                        (lambda: gtsam.Cal3_S2(), "Cal3_S2"), (lambda: np.zeros(6), "Vector")])
def test_value_type_names_the_stored_type(make, name):
    from custom_factors.values import value_type
    v = gtsam.Values()
    v.insert(1, make())
    assert value_type(v, 1, v.dims()[1]) == name == value_type(v, 1)


def test_type_of_guesses_from_the_symbol_and_confirms():
    """A key's type is guessed from earlier keys of its symbol and dimension, and confirmed by its accessor."""
    from gtsam.symbol_shorthand import V
    core = Smoother(Variant.FEJ)
    vals = gtsam.Values()
    vals.insert(V(0), np.array([1.0, 2.0, 3.0]))
    vals.insert(V(1), np.array([4.0, 5.0, 6.0]))
    vals.insert(V(2), gtsam.Pose2(1.0, 2.0, 0.3))           # same symbol and dimension, another type
    vals.insert(V(3), gtsam.Rot3.Rz(0.4))
    core.insert(vals)
    assert [core.type_of(V(i)) for i in range(4)] == ["Vector", "Vector", "Pose2", "Rot3"]


def test_min_norm_solution_is_the_pseudo_inverse():
    from fejgraph.engine.exact_jacobian import _min_norm_solution
    rng = np.random.default_rng(3)
    A, r = rng.normal(size=(9, 21)), rng.normal(size=9)
    np.testing.assert_allclose(_min_norm_solution(A, r), np.linalg.pinv(A) @ r, atol=1e-12)
    A[4] = A[2]                                              # rank deficient: least squares
    np.testing.assert_allclose(_min_norm_solution(A, r), np.linalg.lstsq(A, r, rcond=None)[0], atol=1e-10)
    tall = rng.normal(size=(12, 5))
    np.testing.assert_allclose(_min_norm_solution(tall, np.ones(12)),
                               np.linalg.lstsq(tall, np.ones(12), rcond=None)[0], atol=1e-12)


def test_estimate_gives_each_value_in_its_gtsam_type():
    core = Smoother(Variant.FEJ)
    v = gtsam.Values()
    T = gtsam.Pose3(gtsam.Rot3.Rz(0.3), np.array([1.0, 2.0, 3.0]))
    nav = gtsam.NavState(T, np.array([0.5, 0.0, -0.1]))
    v.insert(X(0), T)
    v.insert(X(1), nav)
    v.insert(L(0), np.array([4.0, 5.0, 6.0]))
    v.insert(X(2), np.arange(7.0))
    core.insert(v)
    assert isinstance(core.estimate(X(0)), gtsam.Pose3) and core.estimate(X(0)).equals(T, 0.0)
    assert isinstance(core.estimate(X(1)), gtsam.NavState) and core.estimate(X(1)).equals(nav, 0.0)
    np.testing.assert_array_equal(core.estimate(L(0)), [4.0, 5.0, 6.0])
    np.testing.assert_array_equal(core.estimate(X(2)), np.arange(7.0))
    with pytest.raises(UnknownKeyError, match="x9"):
        core.estimate(X(9))


def test_windows_without_a_schur_path_stay_dense_up_to_their_own_limit(monkeypatch):
    """Above DENSE_MAX_DIM a window is solved densely only if the landmark Schur path does not apply
    (and it has at most DENSE_NO_SCHUR_MAX_DIM dimensions)."""
    import fejgraph.engine.smoother as smoother_mod
    core = Smoother(Variant.FEJ)
    v = gtsam.Values()
    for i in range(5):
        v.insert(X(i), gtsam.Pose3(gtsam.Rot3(), np.array([i, 0.0, 0.0])))
    core.insert(v)
    core.add_factors([gtsam.PriorFactorPose3(X(i), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1.0))
                      for i in range(5)])
    monkeypatch.setattr(smoother_mod, "DENSE_MAX_DIM", 12)            # 30 dimensions: above it
    for no_schur, expected in ((60, True), (24, False)):
        monkeypatch.setattr(smoother_mod, "DENSE_NO_SCHUR_MAX_DIM", no_schur)
        core._changed()
        assert core._schur_layout_of_window() is None and core.dense() is expected


def test_covariance_of_a_key_without_factors_names_it():
    """A key whose every factor was removed has no information: the error names it (it was a bare
    KeyError on the Schur path)."""
    core = Smoother(Variant.FEJ)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose2())
    v.insert(X(1), gtsam.Pose2(1, 0, 0))
    core.insert(v)
    n = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
    slots = core.add_factors([gtsam.PriorFactorPose2(X(0), gtsam.Pose2(), n),
                              gtsam.BetweenFactorPose2(X(0), X(1), gtsam.Pose2(1, 0, 0), n)])
    assert core.covariance(X(1)).shape == (3, 3)
    core.remove_factors([slots[1]])
    with pytest.raises(UnderconstrainedError, match="x1 has no factor"):
        core.covariance(X(1))
