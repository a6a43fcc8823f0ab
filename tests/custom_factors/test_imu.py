"""IMU factors (custom_factors.imu): Jacobians against numerical derivatives and the FEJ invariant,
through fej_wrap (GTSAM graphs) and through the smoother's native-factor path."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from custom_factors.imu import (ImuKeys, combined_imu_factor, combined_imu_factor_fej, initial_prior_factors, integrate,
                                predict)
from fejgraph import FirstEstimates
from fejgraph.engine import Smoother
from fejgraph.variants import Variant
from sims.imu_synth import ImuNoise
from sims.vins_experiment import limit_blas_threads

limit_blas_threads(1)
KI, KJ, KK = ImuKeys.at(0), ImuKeys.at(1), ImuKeys.at(2)
H = 1e-6


def _pim(rng, n=40, bias=gtsam.imuBias.ConstantBias()):
    acc = np.array([0.3, -0.2, 9.81]) + rng.normal(0, 0.5, (n, 3))
    gyro = np.array([0.1, -0.3, 0.4]) + rng.normal(0, 0.2, (n, 3))
    return integrate(ImuNoise().preintegration_params(), bias, acc, gyro, np.full(n, 1 / 400))


def _state(rng, pose=None):
    pose = pose or gtsam.Pose3(gtsam.Rot3.Rodrigues(*rng.normal(0, 0.5, 3)), rng.normal(0, 2, 3))
    return pose, rng.normal(0, 1.5, 3), gtsam.imuBias.ConstantBias(rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3))


def _values(states: dict) -> gtsam.Values:
    v = gtsam.Values()
    for keys, (T, vel, b) in states.items():
        v.insert(keys.pose, T)
        v.insert(keys.vel, np.asarray(vel, float))
        v.insert(keys.bias, b)
    return v


def _retract(values: gtsam.Values, key: int, d: np.ndarray) -> gtsam.Values:
    out = gtsam.Values(values)
    sym = chr(gtsam.Symbol(key).chr())
    if sym == "x":
        out.update(key, values.atPose3(key).retract(d))
    elif sym == "v":
        out.update(key, values.atVector(key) + d)
    else:
        b = values.atConstantBias(key)
        out.update(key, gtsam.imuBias.ConstantBias(b.accelerometer() + d[:3], b.gyroscope() + d[3:]))
    return out


def numerical_jacobian(factor, values: gtsam.Values) -> np.ndarray:
    """Central differences of ``whitenedError`` in GTSAM's charts, columns in ``factor.keys()`` order."""
    cols = []
    for key in factor.keys():
        d = 6 if chr(gtsam.Symbol(key).chr()) in "xb" else 3
        for j in range(d):
            dx = np.zeros(d)
            dx[j] = H
            cols.append((factor.whitenedError(_retract(values, key, dx))
                         - factor.whitenedError(_retract(values, key, -dx))) / (2 * H))
    return np.stack(cols, axis=1)


def _close(A, B):
    np.testing.assert_allclose(A, B, rtol=1e-4, atol=1e-5 * max(1.0, np.abs(B).max()))


@pytest.fixture()
def rng():
    return np.random.default_rng(11)


def test_combined_imu_factor_jacobians_match_numerical_derivatives(rng):
    pim = _pim(rng)
    Ti, vi, bi = _state(rng)
    Tj, vj = predict(pim, Ti, vi, bi)
    vals = _values({KI: (Ti, vi, bi), KJ: (Tj.retract(rng.normal(0, 0.01, 6)), vj + 0.02, bi)})
    f = combined_imu_factor(pim, KI, KJ)
    assert list(f.keys()) == [KI.pose, KI.vel, KJ.pose, KJ.vel, KI.bias, KJ.bias]
    A, b = f.linearize(vals).jacobian()
    _close(A, numerical_jacobian(f, vals))
    np.testing.assert_allclose(-b, f.whitenedError(vals), atol=1e-9)


def test_predict_is_consistent_with_the_factor(rng):
    pim = _pim(rng)
    Ti, vi, bi = _state(rng)
    Tj, vj = predict(pim, Ti, vi, bi)
    f = combined_imu_factor(pim, KI, KJ)
    assert np.abs(f.whitenedError(_values({KI: (Ti, vi, bi), KJ: (Tj, vj, bi)}))).max() < 1e-6


def _fej_setup(rng):
    pim = _pim(rng)
    Ti, vi, bi = _state(rng)
    Tj, vj = predict(pim, Ti, vi, bi)
    first = {KI: (Ti, vi, bi), KJ: (Tj, vj, bi)}
    moved = {KI: (Ti.retract(rng.normal(0, 0.05, 6)), vi + rng.normal(0, 0.1, 3), bi),
             KJ: (Tj.retract(rng.normal(0, 0.05, 6)), vj + rng.normal(0, 0.1, 3),
                  gtsam.imuBias.ConstantBias(rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3)))}
    # the mixed point: first estimates of poses and velocities, the current biases
    mixed = {k: (first[k][0], first[k][1], moved[k][2]) for k in first}
    return pim, first, moved, mixed


def test_fej_wrap_imu_factor_invariant(rng):
    pim, first, moved, mixed = _fej_setup(rng)
    fe = FirstEstimates()
    for keys, (T, vel, _) in first.items():
        fe.record(keys.pose, T)
        fe.record(keys.vel, np.asarray(vel))
    native = combined_imu_factor(pim, KI, KJ)
    wrapped = combined_imu_factor_fej(pim, KI, KJ, fe)
    cur, mix = _values(moved), _values(mixed)
    # residual at the current values, Jacobian at the mixed point (equal to numerical derivatives there)
    np.testing.assert_allclose(wrapped.error(cur), native.error(cur), rtol=1e-12)
    A, b = wrapped.linearize(cur).jacobian()
    np.testing.assert_allclose(-b, native.whitenedError(cur), rtol=1e-10, atol=1e-10)
    _close(A, numerical_jacobian(native, mix))
    assert np.abs(A - native.linearize(cur).jacobian()[0]).max() > 1e-3 * np.abs(A).max()  # FEJ did change it
    # with no first estimates the wrapper is the native factor
    plain = combined_imu_factor_fej(pim, KI, KJ, FirstEstimates())
    np.testing.assert_allclose(plain.linearize(cur).jacobian()[0], native.linearize(cur).jacobian()[0], rtol=1e-12)


def test_smoother_native_imu_factor_follows_fej(rng):
    """Inside the smoother: after marginalizing clone 0, clone 1's pose and velocity (not its bias)
    carry first estimates, and the IMU factor 1 -> 2 is linearized there while its residual follows."""
    pim01, pim12 = _pim(rng), _pim(rng)
    T0, v0, b0 = _state(rng)
    T1, v1 = predict(pim01, T0, v0, b0)
    T2, v2 = predict(pim12, T1, v1, b0)
    sm = Smoother(Variant.FEJ)
    vals = gtsam.Values()
    for keys, (T, vel) in zip((KI, KJ, KK), ((T0, v0), (T1, v1), (T2, v2))):
        vals.insert(keys.pose, T)
        vals.insert(keys.vel, vel)
        vals.insert(keys.bias, b0)
    sm.insert(vals)
    f12 = combined_imu_factor(pim12, KJ, KK)
    sm.add_factors(initial_prior_factors(KI, T0, v0, b0, [0.01] * 3 + [0.05] * 3, 0.01, [0.02] * 6)
                   + [combined_imu_factor(pim01, KI, KJ), f12])
    res = sm.marginalize(list(KI))
    assert set(res.new_first_estimates) == {KJ.pose, KJ.vel}
    assert not sm.first.exists(KJ.bias)
    first_pose, first_vel = sm.first.atPose3(KJ.pose), sm.first.atVector(KJ.vel)
    # move the current values away from the first estimates (a new measurement would)
    sm.values.update(KJ.pose, T1.retract(rng.normal(0, 0.05, 6)))
    sm.values.update(KJ.vel, v1 + rng.normal(0, 0.1, 3))
    sm.values.update(KJ.bias, gtsam.imuBias.ConstantBias(rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3)))
    mixed = sm.linearization_point()
    assert mixed.atPose3(KJ.pose).equals(first_pose, 0.0) and np.array_equal(mixed.atVector(KJ.vel), first_vel)
    assert mixed.atConstantBias(KJ.bias).equals(sm.values.atConstantBias(KJ.bias), 0.0)   # the bias stays free
    order = gtsam.Ordering()
    for k in sm.keys():
        order.push_back(k)
    H = sm.linearize().augmentedHessian(order)
    n = H.shape[0] - 1
    graph = gtsam.NonlinearFactorGraph()
    for f in sm.factors:
        if f is not None:
            graph.push_back(f)
    H_mixed = graph.linearize(mixed).augmentedHessian(order)
    np.testing.assert_allclose(H[:n, :n], H_mixed[:n, :n], rtol=1e-9, atol=1e-9 * np.abs(H_mixed).max())
    A12, _ = f12.linearize(mixed).jacobian()
    _close(A12, numerical_jacobian(f12, mixed))
    np.testing.assert_allclose(f12.whitenedError(sm.values), -f12.linearize(sm.values).jacobian()[1], rtol=1e-12)
