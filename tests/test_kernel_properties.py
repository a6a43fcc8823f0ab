"""Property-based tests over random poses, points and IMU segments.

tests/test_factor_contract.py already checks, for every batched kernel (mono, stereo, pose prior,
relative pose, pose distance) and several batch sizes: analytic Jacobians against numerical ones, the
batched kernel against single CustomFactors, and the FEJ invariant; and fej_wrap on native factors
(CombinedImuFactor among them) at a fixed segment length. This file adds what was missing:

- random IMU *segments* (length, step, readings, biases, start state all drawn) for GTSAM's
  ``CombinedImuFactor``: its Jacobians against numerical derivatives of its whitened error in GTSAM's
  charts; the smoother's own native-factor linearization (``SlidingWindowSmoother._linearize_native``,
  the "batch" path) against ``fej_wrap`` (the single ``CustomFactor``); and the FEJ invariant
  (residual at the current values, Jacobian frozen at the first estimates while the current values move);
- every kernel with a robust kernel (Huber, Cauchy): the smoother's batched IRLS evaluation with first
  estimates equals a GTSAM ``CustomFactor`` with a ``Robust`` noise model (the weight from the residual
  at the current values scales the residual and the mixed-point Jacobian).

hypothesis: derandomized, no deadline, seeds drawn as integers.
"""
from __future__ import annotations

import itertools

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X
from hypothesis import given, settings
from hypothesis import strategies as st

from custom_factors.factors import kernel_factor
from custom_factors.values import mixed_values, value_at
from custom_factors.wrap import fej_wrap
from fejgraph.linearize import FactorGroup
from fejgraph.robust import Cauchy, Huber
from fejgraph.smoother import SlidingWindowSmoother
from fejgraph.state import State
from fejgraph.variants import Variant
from test_factor_contract import CASE_IDS, CASES, perturb_state, random_poses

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


def _smoother_with(f, vals: gtsam.Values) -> SlidingWindowSmoother:
    sm = SlidingWindowSmoother(Variant.FEJ)
    for k in IMU_KEYS:
        sm.insert(k, value_at(vals, k))
    sm.add_native_factor(f)
    return sm


@pytest.mark.parametrize("fe_keys", FE_SUBSETS, ids=["none", "clone_i", "both_clones", "pose_j", "all"])
@SETTINGS
@given(seg=SEGMENTS)
def test_imu_segment_smoother_path_equals_fej_wrap_and_fej_invariant(fe_keys, seg):
    seed, n, dt = seg
    rng = np.random.default_rng(seed)
    f, first = imu_segment(rng, n, dt)
    sm = _smoother_with(f, first)
    store = {}
    for k in fe_keys:
        sm.state.record_first_estimate(k)
        store[k] = value_at(first, k)
    wrapped = fej_wrap(f, store)
    H_prev = None
    for step in range(2):  # the current values move; the Jacobian must stay at the first estimates
        cur = perturb(rng, first, 0.03 * (step + 1))
        for k in IMU_KEYS:
            sm.state.set_value(k, _as_array(value_at(cur, k)))
        e, H = sm._linearize_native(f, IMU_KEYS)
        A_w, b_w = wrapped.linearize(cur).jacobian()
        np.testing.assert_allclose(e, f.whitenedError(cur), rtol=1e-12, atol=1e-12)   # residual at current
        np.testing.assert_allclose(-b_w, e, rtol=1e-12, atol=1e-12)
        A_mix, _ = f.linearize(mixed_values(cur, IMU_KEYS, store)).jacobian()
        np.testing.assert_allclose(np.hstack(H), A_mix, rtol=1e-10, atol=1e-10 * np.abs(A_mix).max())
        np.testing.assert_allclose(A_w, A_mix, rtol=1e-10, atol=1e-10 * np.abs(A_mix).max())
        A_cur, _ = f.linearize(cur).jacobian()
        moved = np.abs(A_cur - A_mix).max() / np.abs(A_cur).max()
        assert (moved > 1e-9) == bool(fe_keys), moved
        if set(fe_keys) == set(IMU_KEYS):
            if H_prev is not None:
                np.testing.assert_array_equal(np.hstack(H), H_prev)
            H_prev = np.hstack(H)


def _as_array(v):
    if isinstance(v, gtsam.Pose3):
        return v.matrix()
    if isinstance(v, gtsam.imuBias.ConstantBias):
        return np.asarray(v.vector(), float)
    return np.asarray(v, float)


# ----------------------------------------------------------------------------- robust kernels on every kernel
ROBUST = {"huber": Huber(1.0), "cauchy": Cauchy(1.0)}
ROBUST_CASES = [(c, name, fe) for c, name in itertools.product(CASES, ROBUST)
                for fe in ([()] + [(j,) for j in range(len(c.kernel.key_types))])]


@pytest.mark.parametrize("case,robust,fe_idx", ROBUST_CASES,
                         ids=[f"{c.name}-{r}-fe{''.join(map(str, fe)) or 'none'}" for c, r, fe in ROBUST_CASES])
@SETTINGS
@given(seed=SEEDS)
def test_robust_batched_evaluation_equals_gtsam_robust_custom_factor(case, robust, fe_idx, seed):
    rng = np.random.default_rng(seed)
    n = 6
    meas, first = case.sample(rng, n)
    kt = case.kernel.key_types
    rob = ROBUST[robust]
    st_ = State()
    keys = np.array([case.keys(i) for i in range(n)], np.int64)
    for i in range(n):
        for j, t in enumerate(kt):
            st_.insert(int(keys[i, j]), gtsam.Pose3(first[j][i]) if t == "Pose3" else first[j][i])
    store = {}
    for i in range(n):
        for j in fe_idx:
            k = int(keys[i, j])
            st_.record_first_estimate(k)
            store[k] = gtsam.Pose3(first[j][i]) if kt[j] == "Pose3" else first[j][i]
    cur = perturb_state(rng, first, kt, rot=0.05, trans=0.1)
    for i in range(n):
        for j in range(len(kt)):
            st_.set_value(int(keys[i, j]), cur[j][i])
    W = np.broadcast_to(np.diag(1.0 / case.sigmas), (n,) + (len(case.sigmas),) * 2).copy()
    grp = FactorGroup(case.kernel, keys, meas, W, robust=rob)
    e_r, H_r = grp.evaluate(st_, fej=True)
    noise = gtsam.noiseModel.Robust.Create(rob.gtsam(), gtsam.noiseModel.Diagonal.Sigmas(case.sigmas))
    weights = []
    for i in range(n):
        f = kernel_factor(case.kernel, {k: v[i] for k, v in meas.items()}, tuple(int(k) for k in keys[i]), noise, store)
        vals = st_.gtsam_values([int(k) for k in keys[i]])
        A, b = f.linearize(vals).jacobian()
        np.testing.assert_allclose(-b, e_r[i], rtol=1e-9, atol=1e-12)
        H_i = np.hstack([h[i] for h in H_r])
        np.testing.assert_allclose(A, H_i, rtol=1e-8, atol=1e-9 * max(np.abs(A).max(), 1.0))
        assert grp.select(np.arange(n) == i).cost(st_) == pytest.approx(2.0 * f.error(vals), rel=1e-9, abs=1e-15)
        weights.append(rob.weight(np.linalg.norm(np.diag(1.0 / case.sigmas) @ f.unwhitenedError(vals))))
    assert min(weights) < 1.0  # the property was exercised beyond the kernel's threshold
