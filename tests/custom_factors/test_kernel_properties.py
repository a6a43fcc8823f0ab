"""Property-based tests over random poses, points and IMU segments.

tests/custom_factors/test_factor_contract.py already checks, for every batched kernel (mono, stereo, pose prior,
relative pose, pose distance) and several batch sizes: analytic Jacobians against numerical ones, the
batched kernel against single CustomFactors, and the FEJ invariant; and fej_wrap on native factors
(CombinedImuFactor among them) at a fixed segment length. This file adds what was missing:

- random IMU *segments* (length, step, readings, biases, start state all drawn) for GTSAM's
  ``CombinedImuFactor``: its Jacobians against numerical derivatives of its whitened error in GTSAM's
  charts; the smoother's linear system of the factor (``fejgraph.engine.Smoother.linearize``) against
  FEJ's definition and ``fej_wrap`` (the single ``CustomFactor``); and the FEJ invariant (residual at
  the current values, Jacobian frozen at the first estimates while the current values move).

hypothesis: derandomized, no deadline, seeds drawn as integers.
"""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X
from hypothesis import given, settings
from hypothesis import strategies as st

from custom_factors.values import mixed_values, value_at
from custom_factors.wrap import fej_wrap
from fejgraph.engine import Smoother
from fejgraph.variants import Variant
from tests.helpers.poses import random_poses

SETTINGS = settings(deadline=None, max_examples=25, derandomize=True, database=None)
SEEDS = st.integers(0, 2**32 - 1)
IMU_KEYS = (X(0), V(0), X(1), V(1), B(0), B(1))
FE_SUBSETS = [(), (X(0), V(0)), (X(0), V(0), X(1), V(1)), (X(1),), IMU_KEYS]


# ----------------------------------------------------------------------------- random IMU segments
def imu_segment(rng: np.random.Generator, n: int, dt: float):
    """A CombinedImuFactor over ``n`` random readings of step ``dt``, and values near its prediction."""
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(9.81)
    p.setAccelerometerCovariance(np.eye(3) * rng.uniform(1e-4, 1e-2))
    p.setGyroscopeCovariance(np.eye(3) * rng.uniform(1e-6, 1e-3))
    p.setIntegrationCovariance(np.eye(3) * 1e-8)
    p.setBiasAccCovariance(np.eye(3) * rng.uniform(1e-6, 1e-3))
    p.setBiasOmegaCovariance(np.eye(3) * rng.uniform(1e-7, 1e-4))
    bias = gtsam.imuBias.ConstantBias(rng.normal(0, 0.1, 3), rng.normal(0, 0.02, 3))
    pim = gtsam.PreintegratedCombinedMeasurements(p, bias)
    acc0, w0 = rng.normal(0, 1.0, 3) + [0.0, 0.0, 9.81], rng.normal(0, 0.5, 3)
    for _ in range(n):  # a smooth random input: slow random walks around a mean
        acc0, w0 = acc0 + rng.normal(0, 0.2, 3), w0 + rng.normal(0, 0.05, 3)
        pim.integrateMeasurement(acc0, w0, dt)
    f = gtsam.CombinedImuFactor(*IMU_KEYS, pim)
    pose0, vel0 = gtsam.Pose3(random_poses(rng, 1)[0]), rng.normal(0, 2.0, 3)
    nav1 = pim.predict(gtsam.NavState(pose0, vel0), bias)
    vals = gtsam.Values()
    vals.insert(X(0), pose0)
    vals.insert(V(0), vel0)
    vals.insert(X(1), nav1.pose())
    vals.insert(V(1), nav1.velocity())
    vals.insert(B(0), bias)
    vals.insert(B(1), bias)
    return f, perturb(rng, vals, 0.05)


def _retract(v, d: np.ndarray):
    if isinstance(v, gtsam.Pose3):
        return v.retract(d)
    if isinstance(v, gtsam.imuBias.ConstantBias):
        return gtsam.imuBias.ConstantBias(v.accelerometer() + d[:3], v.gyroscope() + d[3:])
    return np.asarray(v, float) + d


def perturb(rng, vals: gtsam.Values, scale: float) -> gtsam.Values:
    out = gtsam.Values()
    for k in IMU_KEYS:
        v = value_at(vals, k)
        s = scale * (0.2 if k in (B(0), B(1)) else 1.0)
        out.insert(k, _retract(v, rng.normal(0, s, 6 if k not in (V(0), V(1)) else 3)))
    return out


def numerical_blocks(f, vals: gtsam.Values, h: float = 1e-6) -> list[np.ndarray]:
    blocks = []
    for k in IMU_KEYS:
        v = value_at(vals, k)
        d = 3 if k in (V(0), V(1)) else 6
        cols = []
        for j in range(d):
            step = np.zeros(d)
            step[j] = h
            vp, vm = gtsam.Values(vals), gtsam.Values(vals)
            vp.update(k, _retract(v, step))
            vm.update(k, _retract(v, -step))
            cols.append((f.whitenedError(vp) - f.whitenedError(vm)) / (2 * h))
        blocks.append(np.stack(cols, axis=1))
    return blocks


def split(A: np.ndarray) -> list[np.ndarray]:
    return np.split(A, np.cumsum([6, 3, 6, 3, 6]), axis=1)  # X0 V0 X1 V1 B0 B1


SEGMENTS = st.tuples(SEEDS, st.integers(2, 60), st.sampled_from([0.0025, 0.005, 0.01]))


@SETTINGS
@given(seg=SEGMENTS)
def test_imu_segment_jacobians_match_numerical(seg):
    seed, n, dt = seg
    f, cur = imu_segment(np.random.default_rng(seed), n, dt)
    A, b = f.linearize(cur).jacobian()
    np.testing.assert_allclose(-b, f.whitenedError(cur), rtol=1e-12, atol=1e-12)
    for k, (Ak, Nk) in enumerate(zip(split(A), numerical_blocks(f, cur))):
        err = np.linalg.norm(Ak - Nk)
        assert err <= 1e-5 * max(np.linalg.norm(Nk), 1.0), f"key {gtsam.DefaultKeyFormatter(IMU_KEYS[k])}: {err:.3g}"


def _ordering() -> gtsam.Ordering:
    o = gtsam.Ordering()
    for k in IMU_KEYS:
        o.push_back(k)
    return o


@pytest.mark.parametrize("fe_keys", FE_SUBSETS, ids=["none", "clone_i", "both_clones", "pose_j", "all"])
@SETTINGS
@given(seg=SEGMENTS)
def test_imu_segment_smoother_system_is_fej_and_follows_the_residual(fe_keys, seg):
    """The smoother's linear system of one CombinedImuFactor: information ``A(x_mixed)^T A(x_mixed)`` and
    linear term ``A(x_mixed)^T b(x)`` (FEJ's definition, the same as :func:`fej_wrap`), frozen while
    the current values move when every key has a first estimate."""
    seed, n, dt = seg
    rng = np.random.default_rng(seed)
    f, first = imu_segment(rng, n, dt)
    sm = Smoother(Variant.FEJ, has_first_estimate=lambda key, type_name: True)  # biases too, for the test
    sm.insert(first)
    sm.add_factors([f])
    sm.record_first_estimates(list(fe_keys))
    store = {k: value_at(first, k) for k in fe_keys}
    wrapped = fej_wrap(f, store)
    order, d = _ordering(), sum(first.dims()[k] for k in IMU_KEYS)
    H_prev = None
    for step in range(2):  # the current values move; the Jacobian must stay at the first estimates
        cur = perturb(rng, first, 0.03 * (step + 1))
        sm.values = gtsam.Values(cur)
        H = sm.linearize().augmentedHessian(order)
        A_mix, _ = f.linearize(mixed_values(cur, IMU_KEYS, store)).jacobian()
        A_w, b_w = wrapped.linearize(cur).jacobian()
        np.testing.assert_allclose(-b_w, f.whitenedError(cur), rtol=1e-12, atol=1e-12)   # residual at current
        np.testing.assert_allclose(A_w, A_mix, rtol=1e-10, atol=1e-10 * np.abs(A_mix).max())
        scale = np.abs(A_mix.T @ A_mix).max()
        np.testing.assert_allclose(H[:d, :d], A_mix.T @ A_mix, rtol=1e-8, atol=1e-10 * scale)
        np.testing.assert_allclose(H[:d, d], A_mix.T @ b_w, rtol=1e-8, atol=1e-10 * np.abs(A_mix.T @ b_w).max())
        A_cur, _ = f.linearize(cur).jacobian()
        moved = np.abs(A_cur - A_mix).max() / np.abs(A_cur).max()
        assert (moved > 1e-9) == bool(fe_keys), moved
        if set(fe_keys) == set(IMU_KEYS):
            if H_prev is not None:
                np.testing.assert_array_equal(H[:d, :d], H_prev)
            H_prev = H[:d, :d].copy()
