"""Contract tests over every factor type (custom_factors.kernels, .factors, .wrap).

One parametrized suite runs the same checks over every kernel and several batch sizes:

(a) analytic Jacobians equal central numerical derivatives in GTSAM's chart
    (poses perturbed as ``T Exp(d)``, points additively);
(b) the batched kernel on N factors equals N single ``CustomFactor`` evaluations;
(c) the FEJ invariant: with a first estimate recorded, the linearized Jacobian stays at the
    first estimate while the current value moves, and the error follows the current value;
(d) the same for ``fej_wrap`` on native GTSAM factors (CombinedImuFactor, GenericStereoFactor3D,
    BetweenFactorPose3, robust BetweenFactorPose3);
(e) our kernels against the native GTSAM factors where the models coincide (errors, analytic
    Jacobians, and numerical derivatives of the native error).

Random inputs come from hypothesis-drawn seeds (derandomized: every run draws the same seeds).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, L, V, X
from hypothesis import given, settings
from hypothesis import strategies as st

from custom_factors.factors import (kernel_factor, make_noise_model, mono_projection_factor, pose_distance_factor,
                                    pose_prior_factor, relative_pose_factor, stereo_projection_factor)
from custom_factors.kernels import MonoProjection, PoseDistance, PosePrior, RelativePose, StereoProjection
from custom_factors.lie import se3_exp, se3_inv
from custom_factors.values import mixed_values, value_at
from custom_factors.wrap import fej_wrap
from fejgraph import FirstEstimates
from tests.helpers.poses import random_poses

SETTINGS = settings(deadline=None, max_examples=50, derandomize=True, database=None)
SEEDS = st.integers(0, 2**32 - 1)
BATCH_SIZES = [1, 4, 16]
STEP = 1e-6            # central-difference step
RTOL = 1e-6            # relative tolerance of numerical Jacobians

# A non-trivial body-to-camera extrinsic: camera looking along body +x, offset from the body origin.
R_BODY_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]) @ gtsam.Rot3.Rodrigues(0.05, -0.1, 0.2).matrix()
T_BODY_CAM = np.eye(4)
T_BODY_CAM[:3, :3], T_BODY_CAM[:3, 3] = R_BODY_CAM, [0.1, -0.05, 0.2]
STEREO = dict(fx=450.0, fy=460.0, cx=320.0, cy=240.0, baseline=0.12)


# ----------------------------------------------------------------------------- sampling helpers

def points_in_front(rng: np.random.Generator, T_world_body: np.ndarray, T_body_cam: np.ndarray) -> np.ndarray:
    """World points at depth 1-8 m inside a +-30 degree cone of each camera."""
    n = len(T_world_body)
    z = rng.uniform(1.0, 8.0, n)
    p_cam = np.stack([rng.uniform(-0.55, 0.55, n) * z, rng.uniform(-0.55, 0.55, n) * z, z], axis=1)
    T_world_cam = T_world_body @ T_body_cam
    return np.einsum("nij,nj->ni", T_world_cam[:, :3, :3], p_cam) + T_world_cam[:, :3, 3]


def small_motion(rng: np.random.Generator, n: int, rot: float, trans: float) -> np.ndarray:
    return se3_exp(np.concatenate([rng.normal(scale=rot, size=(n, 3)), rng.normal(scale=trans, size=(n, 3))], 1))


def error_motion(rng: np.random.Generator, n: int) -> np.ndarray:
    """A pose error whose rotation angle is tiny (1e-9..1e-5 rad, the series branches) or large (1e-2..1.5 rad).

    The band in between, and angles near pi, are covered by ``test_pose_kernels_at_machine_precision``
    (custom_factors.lie loses digits there; see its marker).
    """
    tiny = rng.random((n, 1)) < 0.3
    log_angle = np.where(tiny, rng.uniform(-9, -5, (n, 1)), rng.uniform(-2, np.log10(1.5), (n, 1)))
    w = rng.normal(size=(n, 3))
    w *= 10.0 ** log_angle / np.linalg.norm(w, axis=1, keepdims=True)
    return se3_exp(np.concatenate([w, rng.normal(scale=0.5, size=(n, 3))], 1))


def perturb_state(rng, cur, key_types, rot=0.03, trans=0.05):
    """Move a state a little (poses on the right, points additively)."""
    out = []
    for x, t in zip(cur, key_types):
        out.append(x @ small_motion(rng, len(x), rot, trans) if t == "Pose3" else x + rng.normal(scale=trans, size=x.shape))
    return tuple(out)


# ----------------------------------------------------------------------------- the kernel cases

@dataclass(frozen=True)
class Case:
    """One factor type: its kernel, a sampler of (meas, cur), the builder of one CustomFactor, its sigmas."""

    name: str
    kernel: object
    sample: Callable            # rng, n -> (meas dict of (n, ...), cur tuple of (n, ...))
    build: Callable             # meas_i (unbatched dict), keys, first_estimates -> CustomFactor
    sigmas: np.ndarray          # per residual row
    key_symbols: tuple          # symbol_shorthand functions of the keys, e.g. (X, L)

    def keys(self, i: int) -> tuple:
        # factor i uses keys (sym0(2i), sym1(2i+1)): distinct keys even when both symbols are X
        return tuple(s(2 * i + j) for j, s in enumerate(self.key_symbols))


def _sample_mono(rng, n):
    T = random_poses(rng, n)
    p = points_in_front(rng, T, T_BODY_CAM)
    z = MonoProjection(T_body_cam=T_BODY_CAM).evaluate({"z": np.zeros((n, 2))}, (T, p), jacobians=False)[0]
    return {"z": z + rng.normal(scale=0.01, size=z.shape)}, (T, p)


def _sample_stereo(rng, n):
    T = random_poses(rng, n)
    p = points_in_front(rng, T, T_BODY_CAM)
    z = StereoProjection(**STEREO, T_body_cam=T_BODY_CAM).evaluate({"z": np.zeros((n, 3))}, (T, p), jacobians=False)[0]
    return {"z": z + rng.normal(scale=1.0, size=z.shape)}, (T, p)


def _sample_prior(rng, n):
    T = random_poses(rng, n)
    return {"T": T @ error_motion(rng, n)}, (T,)


def _sample_relative(rng, n):
    Ti, Tj = random_poses(rng, n), random_poses(rng, n)
    return {"T": se3_inv(Ti) @ Tj @ error_motion(rng, n)}, (Ti, Tj)


def _sample_distance(rng, n):
    Ti = random_poses(rng, n)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    Tj = random_poses(rng, n)
    Tj[:, :3, 3] = Ti[:, :3, 3] + u * rng.uniform(0.5, 4.0, (n, 1))
    d = np.linalg.norm(Ti[:, :3, 3] - Tj[:, :3, 3], axis=1) + rng.normal(scale=0.05, size=n)
    return {"d": d}, (Ti, Tj)


MONO_SIGMA, STEREO_SIGMA, DIST_SIGMA = 0.01, 1.5, 0.02
POSE_SIGMAS = np.array([0.05, 0.06, 0.07, 0.1, 0.2, 0.3])

CASES = [
    Case("mono", MonoProjection(T_body_cam=T_BODY_CAM), _sample_mono,
         lambda m, k, fe: mono_projection_factor(k[0], k[1], m["z"], MONO_SIGMA, gtsam.Pose3(T_BODY_CAM), fe),
         np.full(2, MONO_SIGMA), (X, L)),
    Case("stereo", StereoProjection(**STEREO, T_body_cam=T_BODY_CAM), _sample_stereo,
         lambda m, k, fe: stereo_projection_factor(k[0], k[1], m["z"], STEREO_SIGMA, tuple(STEREO.values()),
                                                   T_body_cam=T_BODY_CAM, first_estimates=fe),
         np.full(3, STEREO_SIGMA), (X, L)),
    Case("prior", PosePrior(), _sample_prior,
         lambda m, k, fe: pose_prior_factor(k[0], gtsam.Pose3(m["T"]), POSE_SIGMAS, fe), POSE_SIGMAS, (X,)),
    Case("relative", RelativePose(), _sample_relative,
         lambda m, k, fe: relative_pose_factor(k[0], k[1], gtsam.Pose3(m["T"]), POSE_SIGMAS, fe), POSE_SIGMAS, (X, X)),
    Case("distance", PoseDistance(), _sample_distance,
         lambda m, k, fe: pose_distance_factor(k[0], k[1], m["d"], DIST_SIGMA, fe), np.full(1, DIST_SIGMA), (X, X)),
]
CASE_IDS = [c.name for c in CASES]


def _unbatch(meas: dict, i: int) -> dict:
    return {k: v[i] for k, v in meas.items()}


def _insert(values: gtsam.Values, key: int, x: np.ndarray, key_type: str) -> None:
    values.insert(key, gtsam.Pose3(x) if key_type == "Pose3" else np.asarray(x, dtype=float))


def _values(case: Case, cur: tuple) -> gtsam.Values:
    values = gtsam.Values()
    for i in range(len(cur[0])):
        for key, x, t in zip(case.keys(i), cur, case.kernel.key_types):
            _insert(values, key, x[i], t)
    return values


def _blocks(factor, values) -> tuple[list[np.ndarray], np.ndarray]:
    """Column blocks of the whitened Jacobian and the rhs of ``factor.linearize(values)``."""
    A, b = factor.linearize(values).jacobian()
    dims = [values.extract([k]).dims()[k] for k in factor.keys()]
    return np.split(A, np.cumsum(dims)[:-1], axis=1), b


def numerical_jacobians(kernel, meas, cur, h=STEP) -> list[np.ndarray]:
    """Central differences of the batched kernel error in GTSAM's chart, one (N, m, d) per key."""
    out = []
    for i, (x, t, d) in enumerate(zip(cur, kernel.key_types, kernel.key_dims)):
        cols = []
        for j in range(d):
            delta = np.zeros((len(x), d))
            delta[:, j] = h
            if t == "Pose3":
                xp, xm = x @ se3_exp(delta), x @ se3_exp(-delta)
            else:
                xp, xm = x + delta, x - delta
            ep = kernel.evaluate(meas, cur[:i] + (xp,) + cur[i + 1:], jacobians=False)[0]
            em = kernel.evaluate(meas, cur[:i] + (xm,) + cur[i + 1:], jacobians=False)[0]
            cols.append((ep - em) / (2 * h))
        out.append(np.stack(cols, axis=2))
    return out


def assert_jacobians_close(H, H_ref, rtol=RTOL, what=""):
    """Per factor: ||H - H_ref|| <= rtol * max(||H_ref||, 1) (Frobenius over the factor's blocks)."""
    H, H_ref = np.asarray(H), np.asarray(H_ref)
    err = np.linalg.norm((H - H_ref).reshape(len(H), -1), axis=1)
    scale = np.maximum(np.linalg.norm(H_ref.reshape(len(H), -1), axis=1), 1.0)
    assert np.all(err <= rtol * scale), f"{what}: worst relative Jacobian error {np.max(err / scale):.3g}"


# ----------------------------------------------------------------------------- (a) numerical Jacobians

@pytest.mark.parametrize("n", BATCH_SIZES)
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
@SETTINGS
@given(seed=SEEDS)
def test_jacobians_match_numerical_derivatives(case, n, seed):
    rng = np.random.default_rng(seed)
    meas, cur = case.sample(rng, n)
    e, H = case.kernel.evaluate(meas, cur)
    assert e.shape == (n, case.kernel.residual_dim)
    for k, (Hk, Hn) in enumerate(zip(H, numerical_jacobians(case.kernel, meas, cur))):
        assert Hk.shape == (n, case.kernel.residual_dim, case.kernel.key_dims[k])
        assert_jacobians_close(Hk, Hn, what=f"{case.name} key {k}")


def test_numerical_chart_is_gtsams_retract():
    """The perturbation T @ se3_exp(d) used above is GTSAM's Pose3 retract (the chart of its Jacobians)."""
    rng = np.random.default_rng(0)
    T = random_poses(rng, 5)
    d = rng.normal(scale=0.7, size=(5, 6))
    for Ti, di, Ri in zip(T, d, T @ se3_exp(d)):
        np.testing.assert_allclose(gtsam.Pose3(Ti).retract(di).matrix(), Ri, atol=1e-12)


# ----------------------------------------------------------------------------- (b) batch == single factors

@pytest.mark.parametrize("n", BATCH_SIZES)
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
@SETTINGS
@given(seed=SEEDS)
def test_batched_kernel_equals_single_custom_factors(case, n, seed):
    rng = np.random.default_rng(seed)
    meas, cur = case.sample(rng, n)
    e, H = case.kernel.evaluate(meas, cur)
    values = _values(case, cur)
    W = 1.0 / case.sigmas
    for i in range(n):
        f = case.build(_unbatch(meas, i), case.keys(i), None)
        assert list(f.keys()) == list(case.keys(i)) and f.dim() == case.kernel.residual_dim
        np.testing.assert_allclose(f.unwhitenedError(values), e[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(f.error(values), 0.5 * np.sum((W * e[i]) ** 2), rtol=1e-10)
        blocks, b = _blocks(f, values)
        np.testing.assert_allclose(b, -W * e[i], rtol=1e-12, atol=1e-9)
        for A_k, H_k in zip(blocks, H):
            np.testing.assert_allclose(A_k, W[:, None] * H_k[i], rtol=1e-12, atol=1e-9)


# ----------------------------------------------------------------------------- (c) the FEJ invariant

FE_SUBSETS = [(c, s) for c in CASES for s in ([(0,)] if len(c.key_symbols) == 1 else [(0,), (1,), (0, 1)])]


@pytest.mark.parametrize("n", [1, 5])
@pytest.mark.parametrize("case,fe_idx", FE_SUBSETS, ids=[f"{c.name}-fe{''.join(map(str, s))}" for c, s in FE_SUBSETS])
@SETTINGS
@given(seed=SEEDS)
def test_fej_invariant(case, fe_idx, n, seed):
    rng = np.random.default_rng(seed)
    meas, first = case.sample(rng, n)
    kt = case.kernel.key_types
    store = FirstEstimates()
    factors = [case.build(_unbatch(meas, i), case.keys(i), store) for i in range(n)]
    W = (1.0 / case.sigmas)[:, None]

    # before any first estimate is recorded the factor linearizes at the current values
    cur = perturb_state(rng, first, kt)
    values = _values(case, cur)
    e_cur, H_cur = case.kernel.evaluate(meas, cur)
    for i, f in enumerate(factors):
        for A_k, H_k in zip(_blocks(f, values)[0], H_cur):
            np.testing.assert_allclose(A_k, W * H_k[i], rtol=1e-12, atol=1e-9)

    # record first estimates (poses as Pose3, points as arrays) after the factors were built
    for i in range(n):
        for j in fe_idx:
            key = case.keys(i)[j]
            store.record(key, gtsam.Pose3(first[j][i]) if kt[j] == "Pose3" else first[j][i])
    e_first = case.kernel.evaluate(meas, first, jacobians=False)[0]

    all_fe = len(fe_idx) == len(kt)
    A_prev = None
    for step in range(2):  # the current value keeps moving; the Jacobian stays at the first estimate
        cur = perturb_state(rng, cur, kt)
        values = _values(case, cur)
        mixed = tuple(first[j] if j in fe_idx else cur[j] for j in range(len(kt)))
        e_cur, H_cur = case.kernel.evaluate(meas, cur)
        _, H_mix = case.kernel.evaluate(meas, mixed)                 # Jacobian at the mixed point
        e_fej, H_fej = case.kernel.evaluate(meas, cur, mixed)        # the batched FEJ call
        np.testing.assert_array_equal(e_fej, e_cur)
        for i, f in enumerate(factors):
            np.testing.assert_allclose(f.unwhitenedError(values), e_cur[i], rtol=1e-12, atol=1e-12)
            blocks, b = _blocks(f, values)
            np.testing.assert_allclose(b, -W[:, 0] * e_cur[i], rtol=1e-12, atol=1e-9)
            moved = 0.0
            for A_k, Hm_k, Hf_k, Hc_k in zip(blocks, H_mix, H_fej, H_cur):
                np.testing.assert_allclose(A_k, W * Hm_k[i], rtol=1e-12, atol=1e-9)
                np.testing.assert_allclose(Hf_k[i], Hm_k[i], rtol=1e-12, atol=1e-12)
                moved = max(moved, np.abs(Hc_k[i] - Hm_k[i]).max() / max(np.abs(Hm_k[i]).max(), 1e-3))
            assert moved > 1e-6, "the Jacobian at the current value should differ from the one at the first estimate"
            assert np.abs(e_cur[i] - e_first[i]).max() > 1e-9, "the error must follow the current value"
        if all_fe:   # every key frozen: the linearized Jacobian does not move at all
            A_now = [np.hstack(_blocks(f, values)[0]) for f in factors]
            if A_prev is not None:
                for a0, a1 in zip(A_prev, A_now):
                    np.testing.assert_array_equal(a1, a0)
            A_prev = A_now


def test_first_estimates_as_matrices_and_dicts():
    """Any object with .get works as the store; poses may be (4, 4) arrays."""
    rng = np.random.default_rng(1)
    meas, first = _sample_mono(rng, 1)
    cur = perturb_state(rng, first, ("Pose3", "Point3"))
    values = _values(CASES[0], cur)
    store = {X(0): first[0][0], L(1): first[1][0]}
    f = CASES[0].build(_unbatch(meas, 0), CASES[0].keys(0), store)
    _, H = CASES[0].kernel.evaluate(meas, first)
    blocks, _ = _blocks(f, values)
    for A_k, H_k in zip(blocks, H):
        np.testing.assert_allclose(A_k, H_k[0] / MONO_SIGMA, rtol=1e-12)


# ----------------------------------------------------------------------------- (d) fej_wrap on native factors

def _perturb_values(rng, values: gtsam.Values, keys, scale=0.05) -> gtsam.Values:
    out = gtsam.Values()
    for k in keys:
        v = value_at(values, k)
        if isinstance(v, gtsam.Pose3):
            out.insert(k, v.retract(rng.normal(scale=scale, size=6)))
        elif isinstance(v, gtsam.imuBias.ConstantBias):
            out.insert(k, gtsam.imuBias.ConstantBias(v.accelerometer() + rng.normal(scale=scale, size=3),
                                                     v.gyroscope() + rng.normal(scale=scale / 5, size=3)))
        else:
            out.insert(k, np.asarray(v) + rng.normal(scale=scale, size=np.shape(v)))
    return out


def _imu_factor(rng):
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(9.81)
    params.setAccelerometerCovariance(np.eye(3) * 1e-3)
    params.setGyroscopeCovariance(np.eye(3) * 1e-4)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    params.setBiasAccCovariance(np.eye(3) * 1e-4)
    params.setBiasOmegaCovariance(np.eye(3) * 1e-5)
    bias = gtsam.imuBias.ConstantBias(rng.normal(scale=0.05, size=3), rng.normal(scale=0.01, size=3))
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    for _ in range(10):
        pim.integrateMeasurement(np.array([0, 0, 9.81]) + rng.normal(scale=0.5, size=3),
                                 rng.normal(scale=0.3, size=3), 0.01)
    factor = gtsam.CombinedImuFactor(X(0), V(0), X(1), V(1), B(0), B(1), pim)
    pose0 = gtsam.Pose3(random_poses(rng, 1)[0])
    vel0 = rng.normal(size=3)
    nav1 = pim.predict(gtsam.NavState(pose0, vel0), bias)
    values = gtsam.Values()
    values.insert(X(0), pose0)
    values.insert(V(0), vel0)
    values.insert(X(1), nav1.pose())
    values.insert(V(1), nav1.velocity())
    values.insert(B(0), bias)
    values.insert(B(1), bias)
    return factor, values


def _stereo_native(rng):
    T = random_poses(rng, 1)
    p = points_in_front(rng, T, np.eye(4))[0]
    K = gtsam.Cal3_S2Stereo(STEREO["fx"], STEREO["fy"], 0.0, STEREO["cx"], STEREO["cy"], STEREO["baseline"])
    z = gtsam.StereoCamera(gtsam.Pose3(T[0]), K).project(p)
    z = gtsam.StereoPoint2(z.uL() + rng.normal(), z.uR() + rng.normal(), z.v() + rng.normal())
    factor = gtsam.GenericStereoFactor3D(z, gtsam.noiseModel.Isotropic.Sigma(3, 1.5), X(0), L(0), K)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(T[0]))
    values.insert(L(0), p)
    return factor, values


def _between_native(rng, robust=False):
    Ti, Tj = random_poses(rng, 2)
    noise = gtsam.noiseModel.Diagonal.Sigmas(POSE_SIGMAS)
    if robust:
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.0), noise)
    T_ij = gtsam.Pose3(se3_inv(Ti) @ Tj @ small_motion(rng, 1, 0.3, 0.3)[0])
    factor = gtsam.BetweenFactorPose3(X(0), X(1), T_ij, noise)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(Ti))
    values.insert(X(1), gtsam.Pose3(Tj))
    return factor, values


NATIVE = {
    "imu": (_imu_factor, [(), (X(0), V(0)), (X(0), V(0), X(1), V(1)), (X(0), V(0), X(1), V(1), B(0), B(1))]),
    "stereo": (_stereo_native, [(), (X(0),), (L(0),), (X(0), L(0))]),
    "between": (_between_native, [(), (X(0),), (X(0), X(1))]),
    "between_huber": (lambda rng: _between_native(rng, robust=True), [(), (X(0),), (X(0), X(1))]),
}
NATIVE_CASES = [(name, fe) for name, (_, subsets) in NATIVE.items() for fe in subsets]


@pytest.mark.parametrize("name,fe_keys", NATIVE_CASES,
                         ids=[f"{n}-{'+'.join(gtsam.DefaultKeyFormatter(k) for k in fe) or 'none'}" for n, fe in NATIVE_CASES])
@settings(deadline=None, max_examples=25, derandomize=True, database=None)
@given(seed=SEEDS)
def test_fej_wrap_native_factor(name, fe_keys, seed):
    rng = np.random.default_rng(seed)
    native, first = NATIVE[name][0](rng)
    keys = list(native.keys())
    store = {k: value_at(first, k) for k in fe_keys}
    wrapped = fej_wrap(native, store)
    assert list(wrapped.keys()) == keys and wrapped.dim() == native.dim()
    robust = isinstance(native.noiseModel(), gtsam.noiseModel.Robust)
    gaussian = native.cloneWithNewNoiseModel(native.noiseModel().noise()) if robust else native

    for step in range(2):
        cur = _perturb_values(rng, first, keys, scale=0.05 * (step + 1))
        np.testing.assert_allclose(wrapped.unwhitenedError(cur), gaussian.whitenedError(cur), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(wrapped.error(cur), native.error(cur), rtol=1e-10, atol=1e-14)
        A, b = wrapped.linearize(cur).jacobian()
        A_mix, b_mix = gaussian.linearize(mixed_values(cur, keys, store)).jacobian()
        A_cur, b_cur = native.linearize(cur).jacobian()
        if robust:   # Robust(m, Unit) reweights with the weight of the current residual: b = sqrt(w) b_gauss
            _, b_gauss = gaussian.linearize(cur).jacobian()
            sqrt_w = np.linalg.norm(b) / np.linalg.norm(b_gauss)
            np.testing.assert_allclose(b, b_cur, rtol=1e-10, atol=1e-12)
            A_mix = sqrt_w * A_mix
        else:
            np.testing.assert_allclose(b, -native.whitenedError(cur), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(A, A_mix, rtol=1e-10, atol=1e-10 * np.abs(A_mix).max())
        if not fe_keys:
            np.testing.assert_allclose(A, A_cur, rtol=1e-10, atol=1e-10 * np.abs(A_cur).max())
        else:
            assert np.abs(A - A_cur).max() > 1e-8 * np.abs(A_cur).max(), "first estimates must change the Jacobian"


def test_fej_wrap_rejects_bad_inputs():
    rng = np.random.default_rng(3)
    native, values = _between_native(rng)
    with pytest.raises(TypeError, match="NoiseModelFactor"):
        fej_wrap(gtsam.JacobianFactor(), {})
    with pytest.raises(TypeError, match="get"):
        fej_wrap(native, None)
    constrained = gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(), gtsam.noiseModel.Constrained.All(6))
    with pytest.raises(ValueError, match="constrained"):
        fej_wrap(constrained, {})
    wrapped = fej_wrap(native, {X(0): value_at(values, X(0))})
    missing = gtsam.Values()
    missing.insert(X(1), values.atPose3(X(1)))
    with pytest.raises(Exception, match="x0|X0|key"):
        wrapped.linearize(missing)


# ----------------------------------------------------------------------------- (e) kernels vs native factors

def _native_numerical(native, values: gtsam.Values, h=STEP) -> list[np.ndarray]:
    """Central differences of the native unwhitened error in GTSAM's chart (retract), one block per key."""
    keys = list(native.keys())
    blocks = []
    for k in keys:
        x = value_at(values, k)
        d = 6 if isinstance(x, gtsam.Pose3) else 3
        cols = []
        for j in range(d):
            delta = np.zeros(d)
            delta[j] = h
            errs = []
            for s in (1, -1):
                v = gtsam.Values()
                for kk in keys:
                    if kk != k:
                        v.insert(kk, value_at(values, kk))
                    else:
                        v.insert(k, x.retract(s * delta) if d == 6 else x + s * delta)
                errs.append(native.unwhitenedError(v))
            cols.append((errs[0] - errs[1]) / (2 * h))
        blocks.append(np.stack(cols, axis=1))
    return blocks


def _native_mono(meas, i, T_bc):
    K = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)
    unit = gtsam.noiseModel.Unit.Create(2)
    if T_bc is None:
        return gtsam.GenericProjectionFactorCal3_S2(meas["z"][i], unit, X(0), L(1), K)
    return gtsam.GenericProjectionFactorCal3_S2(meas["z"][i], unit, X(0), L(1), K, gtsam.Pose3(T_bc))


def _native_stereo(meas, i, T_bc):
    K = gtsam.Cal3_S2Stereo(STEREO["fx"], STEREO["fy"], 0.0, STEREO["cx"], STEREO["cy"], STEREO["baseline"])
    z = gtsam.StereoPoint2(*meas["z"][i])
    unit = gtsam.noiseModel.Unit.Create(3)
    if T_bc is None:
        return gtsam.GenericStereoFactor3D(z, unit, X(0), L(1), K)
    return gtsam.GenericStereoFactor3D(z, unit, X(0), L(1), K, gtsam.Pose3(T_bc))


@dataclass(frozen=True)
class NativePair:
    name: str
    kernel: object
    sample: Callable
    native: Callable            # meas, i -> native factor on keys (k0, k1) with a Unit model
    keys: tuple


def _mono_identity(rng, n):
    T = random_poses(rng, n)
    p = points_in_front(rng, T, np.eye(4))
    z = MonoProjection().evaluate({"z": np.zeros((n, 2))}, (T, p), jacobians=False)[0]
    return {"z": z + rng.normal(scale=0.01, size=z.shape)}, (T, p)


def _stereo_identity(rng, n):
    T = random_poses(rng, n)
    p = points_in_front(rng, T, np.eye(4))
    z = StereoProjection(**STEREO).evaluate({"z": np.zeros((n, 3))}, (T, p), jacobians=False)[0]
    return {"z": z + rng.normal(scale=1.0, size=z.shape)}, (T, p)


PAIRS = [
    NativePair("mono-identity", MonoProjection(), _mono_identity, lambda m, i: _native_mono(m, i, None), (X(0), L(1))),
    NativePair("mono-extrinsic", MonoProjection(T_body_cam=T_BODY_CAM), _sample_mono,
               lambda m, i: _native_mono(m, i, T_BODY_CAM), (X(0), L(1))),
    NativePair("stereo-identity", StereoProjection(**STEREO), _stereo_identity,
               lambda m, i: _native_stereo(m, i, None), (X(0), L(1))),
    NativePair("stereo-extrinsic", StereoProjection(**STEREO, T_body_cam=T_BODY_CAM), _sample_stereo,
               lambda m, i: _native_stereo(m, i, T_BODY_CAM), (X(0), L(1))),
    NativePair("between", RelativePose(), _sample_relative,
               lambda m, i: gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(m["T"][i]), gtsam.noiseModel.Unit.Create(6)),
               (X(0), X(1))),
    NativePair("prior", PosePrior(), _sample_prior,
               lambda m, i: gtsam.PriorFactorPose3(X(0), gtsam.Pose3(m["T"][i]), gtsam.noiseModel.Unit.Create(6)), (X(0),)),
    NativePair("range", PoseDistance(), _sample_distance,
               lambda m, i: gtsam.RangeFactorPose3(X(0), X(1), float(m["d"][i]), gtsam.noiseModel.Unit.Create(1)),
               (X(0), X(1))),
]


@pytest.mark.parametrize("pair", PAIRS, ids=[p.name for p in PAIRS])
@SETTINGS
@given(seed=SEEDS)
def test_kernels_match_native_factors(pair, seed):
    rng = np.random.default_rng(seed)
    n = 3
    meas, cur = pair.sample(rng, n)
    e, H = pair.kernel.evaluate(meas, cur)
    for i in range(n):
        native = pair.native(meas, i)
        values = gtsam.Values()
        for key, x, t in zip(pair.keys, cur, pair.kernel.key_types):
            _insert(values, key, x[i], t)
        np.testing.assert_allclose(native.unwhitenedError(values), e[i], rtol=1e-9, atol=1e-9)
        A, _ = native.linearize(values).jacobian()
        H_native = np.split(A, np.cumsum(pair.kernel.key_dims)[:-1], axis=1)
        for k, (H_k, Hn_k, Hnum_k) in enumerate(zip(H, H_native, _native_numerical(native, values))):
            assert_jacobians_close(H_k[i][None], Hn_k[None], rtol=1e-9, what=f"{pair.name} analytic key {k}")
            assert_jacobians_close(H_k[i][None], Hnum_k[None], what=f"{pair.name} numerical key {k}")


@pytest.mark.parametrize("angle", [1.5e-4, 5e-4, 9e-4, np.pi - 5e-4],
                         ids=["1.5e-4", "5e-4", "9e-4", "pi-5e-4"])
@pytest.mark.parametrize("kernel", ["relative", "prior"])
def test_pose_kernels_at_machine_precision(kernel, angle):
    """RelativePose/PosePrior errors equal the exact Log to 1e-11, Jacobians GTSAM's, at small and near-pi angles."""
    rng = np.random.default_rng(11)
    n = 20
    w = rng.normal(size=(n, 3))
    w *= angle / np.linalg.norm(w, axis=1, keepdims=True)
    xi = np.concatenate([w, rng.normal(scale=2.0, size=(n, 3))], axis=1)
    T = random_poses(rng, n)
    E = np.stack([gtsam.Pose3.Expmap(x).matrix() for x in xi])          # exact error pose
    if kernel == "prior":
        meas, cur, k = {"T": T}, (T @ E,), PosePrior()
        natives = [gtsam.PriorFactorPose3(X(0), gtsam.Pose3(Ti), gtsam.noiseModel.Unit.Create(6)) for Ti in T]
    else:
        Tj = random_poses(rng, n)
        meas, cur, k = {"T": se3_inv(T) @ Tj @ se3_inv(E)}, (T, Tj), RelativePose()
        natives = [gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(m), gtsam.noiseModel.Unit.Create(6))
                   for m in meas["T"]]
    e, H = k.evaluate(meas, cur)
    np.testing.assert_allclose(e, xi, rtol=0, atol=1e-11)                # the error is the exact Log
    jac_atol = 1e-6 if angle > 3 else 1e-10   # near pi GTSAM's own LogmapDerivative is good to ~1e-7 only
    for i, native in enumerate(natives):
        values = gtsam.Values()
        for key, x in zip((X(0), X(1)), cur):
            values.insert(key, gtsam.Pose3(x[i]))
        A, _ = native.linearize(values).jacobian()
        np.testing.assert_allclose(np.concatenate([Hk[i] for Hk in H], axis=1), A, rtol=0, atol=jac_atol)


# ----------------------------------------------------------------------------- builders: inputs and options

def test_builders_validate_inputs():
    with pytest.raises(ValueError, match="2 entries"):
        mono_projection_factor(X(0), L(0), [0.1, 0.2, 0.3], 0.01)
    with pytest.raises(ValueError, match="finite and positive"):
        mono_projection_factor(X(0), L(0), [0.1, 0.2], -1.0)
    with pytest.raises(ValueError, match="not finite"):
        mono_projection_factor(X(0), L(0), [np.nan, 0.2], 0.01)
    with pytest.raises(ValueError, match="dimension"):
        pose_prior_factor(X(0), gtsam.Pose3(), gtsam.noiseModel.Unit.Create(3))
    with pytest.raises(ValueError, match="1 or 6 sigmas"):
        relative_pose_factor(X(0), X(1), gtsam.Pose3(), [0.1, 0.2])
    with pytest.raises(ValueError, match="takes 2 keys"):
        kernel_factor(RelativePose(), {"T": gtsam.Pose3()}, [X(0)], gtsam.noiseModel.Unit.Create(6))
    with pytest.raises(ValueError, match="distinct"):
        relative_pose_factor(X(0), X(0), gtsam.Pose3(), 0.1)
    with pytest.raises(ValueError, match="skew"):
        stereo_projection_factor(X(0), L(0), [1, 2, 3], 1.0, gtsam.Cal3_S2Stereo(400, 400, 1.0, 320, 240, 0.1))
    with pytest.raises(ValueError, match="baseline"):
        stereo_projection_factor(X(0), L(0), [1, 2, 3], 1.0, (400, 400, 320, 240, 0.0))
    with pytest.raises(ValueError, match="non-negative"):
        pose_distance_factor(X(0), X(1), -1.0, 0.1)


def test_stereo_calibration_forms_agree():
    """A StereoProjection kernel, a Cal3_S2Stereo and a tuple give the same factor; StereoPoint2 is accepted."""
    rng = np.random.default_rng(5)
    meas, cur = _stereo_identity(rng, 1)
    values = _values(CASES[1], cur)
    z = meas["z"][0]
    K = gtsam.Cal3_S2Stereo(STEREO["fx"], STEREO["fy"], 0.0, STEREO["cx"], STEREO["cy"], STEREO["baseline"])
    forms = [StereoProjection(**STEREO), K, tuple(STEREO.values())]
    ref = stereo_projection_factor(X(0), L(1), gtsam.StereoPoint2(*z), 1.0, K).linearize(values).jacobian()
    for calib in forms:
        A, b = stereo_projection_factor(X(0), L(1), z, 1.0, calib).linearize(values).jacobian()
        np.testing.assert_allclose(A, ref[0], rtol=1e-12)
        np.testing.assert_allclose(b, ref[1], rtol=1e-12)


def test_noise_models_and_fixed_size_points():
    """Robust models pass through; points stored as fixed-size Point3 (insertPoint3) are read."""
    huber = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.0),
                                           gtsam.noiseModel.Isotropic.Sigma(2, 0.01))
    assert make_noise_model(huber, 2) is huber
    assert isinstance(make_noise_model([0.1, 0.2], 2), gtsam.noiseModel.Diagonal)
    rng = np.random.default_rng(6)
    meas, cur = _mono_identity(rng, 1)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(cur[0][0]))
    values.insertPoint3(L(0), cur[1][0])
    f = mono_projection_factor(X(0), L(0), meas["z"][0], huber)
    e = MonoProjection().evaluate(meas, cur, jacobians=False)[0][0]
    np.testing.assert_allclose(f.unwhitenedError(values), e, rtol=1e-12)
    assert f.error(values) <= 0.5 * np.sum((e / 0.01) ** 2) + 1e-12   # Huber never exceeds the quadratic


def test_custom_factor_in_an_optimizer():
    """The CustomFactors run inside GTSAM's LM (interop): a prior and a between chain converge."""
    rng = np.random.default_rng(7)
    T0, T1 = random_poses(rng, 2)
    T01 = se3_inv(T0) @ T1
    graph = gtsam.NonlinearFactorGraph()
    graph.add(pose_prior_factor(X(0), gtsam.Pose3(T0), 0.01))
    graph.add(relative_pose_factor(X(0), X(1), gtsam.Pose3(T01), 0.01))
    graph.add(pose_distance_factor(X(0), X(1), np.linalg.norm(T01[:3, 3]), 0.01))
    init = gtsam.Values()
    init.insert(X(0), gtsam.Pose3(T0 @ small_motion(rng, 1, 0.1, 0.1)[0]))
    init.insert(X(1), gtsam.Pose3(T1 @ small_motion(rng, 1, 0.1, 0.1)[0]))
    result = gtsam.LevenbergMarquardtOptimizer(graph, init).optimize()
    np.testing.assert_allclose(result.atPose3(X(1)).matrix(), T1, atol=1e-6)
