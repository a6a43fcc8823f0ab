"""custom_factors.lie against GTSAM's own maps (Rot3/Pose3 Expmap, Logmap, inverse, AdjointMap,
ExpmapDerivative), element by element over rotation angles in every branch: the series near 0
(1e-9..1e-4 rad), the closed forms (1e-4..3 rad) and the near-pi branch of the logarithm (3..pi)."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from custom_factors import lie

N_TINY, N_MID, N_PI = 40, 80, 40


@pytest.fixture(scope="module")
def tangents():
    """(w, v): rotation vectors with angles in the three branches, translations of a few metres (seeded)."""
    rng = np.random.default_rng(20261218)
    angles = np.r_[10 ** rng.uniform(-9, -4, N_TINY), rng.uniform(1e-4, 3.0, N_MID), rng.uniform(3.0, np.pi - 1e-6, N_PI)]
    axes = rng.normal(size=(len(angles), 3))
    w = axes / np.linalg.norm(axes, axis=1, keepdims=True) * angles[:, None]
    return w, rng.normal(scale=2.0, size=w.shape)


def test_skew_is_the_cross_product():
    rng = np.random.default_rng(1)
    w, u = rng.normal(size=(2, 50, 3))
    np.testing.assert_array_equal(np.einsum("nij,nj->ni", lie.skew(w), u), np.cross(w, u))
    np.testing.assert_array_equal(lie.skew(w), -np.swapaxes(lie.skew(w), -1, -2))


def test_so3_exp_and_log_equal_gtsams(tangents):
    w, _ = tangents
    R_ref = np.stack([gtsam.Rot3.Expmap(x).matrix() for x in w])
    np.testing.assert_allclose(lie.so3_exp(w), R_ref, rtol=0, atol=1e-14)
    w_ref = np.stack([gtsam.Rot3.Logmap(gtsam.Rot3(R)) for R in R_ref])
    np.testing.assert_allclose(lie.so3_log(R_ref), w_ref, rtol=0, atol=1e-12)   # measured 1.6e-14
    np.testing.assert_allclose(lie.so3_log(R_ref), w, rtol=0, atol=1e-9)        # |w| < pi: Log inverts Exp


def test_se3_exp_log_inverse_and_adjoint_equal_gtsams(tangents):
    xi = np.concatenate(tangents, axis=1)
    poses = [gtsam.Pose3.Expmap(x) for x in xi]
    T_ref = np.stack([p.matrix() for p in poses])
    np.testing.assert_allclose(lie.se3_exp(xi), T_ref, rtol=0, atol=1e-13)
    log_ref = np.stack([gtsam.Pose3.Logmap(p) for p in poses])
    below = N_TINY + N_MID  # angles <= 3 rad; nearer pi GTSAM's Pose3 Logmap loses digits (4e-9 at pi - 2e-4)
    np.testing.assert_allclose(lie.se3_log(T_ref)[:below], log_ref[:below], rtol=0, atol=1e-12)
    np.testing.assert_allclose(lie.se3_log(T_ref), xi, rtol=0, atol=1e-12)   # Log inverts Exp in every branch
    np.testing.assert_allclose(lie.se3_inv(T_ref), np.stack([p.inverse().matrix() for p in poses]), rtol=0, atol=1e-14)
    np.testing.assert_allclose(lie.se3_adjoint(T_ref), np.stack([p.AdjointMap() for p in poses]), rtol=0, atol=1e-13)


def test_jacobians_equal_gtsams_expmap_derivatives(tangents):
    """GTSAM's ``ExpmapDerivative`` is the right Jacobian: ``J_r(w) = J_l(-w) = J_l(w)^T`` on SO(3)."""
    w, v = tangents
    Jr = np.stack([gtsam.Rot3.ExpmapDerivative(x) for x in w])
    np.testing.assert_allclose(lie.so3_left_jacobian(-w), Jr, rtol=0, atol=1e-14)
    np.testing.assert_allclose(lie.so3_left_jacobian(w), np.swapaxes(Jr, -1, -2), rtol=0, atol=1e-14)
    np.testing.assert_allclose(lie.so3_left_jacobian_inv(w), np.linalg.inv(np.swapaxes(Jr, -1, -2)), rtol=0, atol=1e-12)
    xi = np.concatenate([w, v], axis=1)
    Jr6 = np.stack([gtsam.Pose3.ExpmapDerivative(x) for x in xi])
    np.testing.assert_allclose(lie.se3_right_jacobian_inv(xi), np.linalg.inv(Jr6), rtol=0, atol=1e-11)  # measured 4.6e-14


def test_any_leading_batch_shape_gives_the_elementwise_result(tangents):
    w, v = tangents
    xi = np.concatenate([w, v], axis=1)[:120].reshape(4, 30, 6)
    T = lie.se3_exp(xi)
    assert T.shape == (4, 30, 4, 4)
    for i, j in ((0, 0), (1, 7), (3, 29)):
        np.testing.assert_array_equal(T[i, j], lie.se3_exp(xi[i, j][None])[0])
        np.testing.assert_array_equal(lie.se3_log(T)[i, j], lie.se3_log(T[i, j][None])[0])
    assert lie.so3_exp(w[0]).shape == (3, 3) and lie.so3_log(lie.so3_exp(w[0])).shape == (3,)
