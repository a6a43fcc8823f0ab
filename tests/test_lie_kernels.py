"""The compiled SE(3) exp/log (fejgraph._lie_kernels) against the numpy reference (custom_factors.lie)
and GTSAM, on random seeded tangent vectors over the whole range of angles: the series below 1e-4 rad,
the closed forms, and the rotations beyond 3.0 rad that the compiled log hands to numpy."""
import gtsam
import numpy as np
import pytest

from custom_factors.lie import se3_exp, se3_log
from fejgraph._lie_kernels import se3_exp_batch, se3_log_batch

ANGLES = [0.0, 1e-9, 5e-5, 2e-4, 0.1, 1.0, 2.5, 2.99, 3.05, np.pi - 1e-6]


def _xi(rng, angle, n=64):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return np.c_[axis * angle, rng.normal(0, 2.0, (n, 3))]


@pytest.mark.parametrize("angle", ANGLES)
def test_compiled_exp_equals_numpy_and_gtsam(angle):
    xi = _xi(np.random.default_rng(11), angle)
    T = se3_exp_batch(xi)
    np.testing.assert_allclose(T, se3_exp(xi), rtol=0, atol=1e-14)
    np.testing.assert_allclose(T, np.stack([gtsam.Pose3.Expmap(x).matrix() for x in xi]), rtol=0, atol=1e-13)


@pytest.mark.parametrize("angle", ANGLES)
def test_compiled_log_equals_numpy_and_gtsam(angle):
    xi = _xi(np.random.default_rng(12), angle)
    T = se3_exp(xi)
    out = se3_log_batch(T)
    np.testing.assert_allclose(out, se3_log(T), rtol=0, atol=1e-13)
    np.testing.assert_allclose(out, np.stack([gtsam.Pose3.Logmap(gtsam.Pose3(t)) for t in T]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(out, xi, rtol=0, atol=1e-9)   # |w| <= pi: Log(Exp(xi)) = xi


def test_compiled_log_of_a_mixed_batch_with_one_rotation_near_pi():
    """One rotation beyond 3.0 rad sends the whole batch to numpy; the others are unchanged by it."""
    rng = np.random.default_rng(13)
    xi = np.vstack([_xi(rng, 0.3, 8), _xi(rng, np.pi - 1e-3, 1)])
    T = se3_exp(xi)
    np.testing.assert_array_equal(se3_log_batch(T), se3_log(T))
    np.testing.assert_allclose(se3_log_batch(T[:8]), se3_log(T[:8]), rtol=0, atol=1e-14)
