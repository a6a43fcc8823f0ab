"""Two-view geometry of normalized observations (fejgraph.frontend.triangulation): the DLT recovers a point
exactly from noiseless views and to the noise from noisy ones, NaN at infinity, and the ray angle."""
import numpy as np
import pytest

from custom_factors.lie import se3_exp
from fejgraph.frontend.triangulation import ray_angle_deg, triangulate_dlt


def _views(rng, p, n):
    """``n`` cameras ``T_world_cam`` about 5 m from ``p`` looking roughly at it, and their observations."""
    Ts, zs = [], []
    for _ in range(n):
        T = se3_exp(np.r_[rng.normal(0, 0.1, 3), rng.normal(0, 1.0, 3)])
        T[:3, 3] += p - T[:3, :3] @ np.array([0, 0, 5.0])          # the point about 5 m ahead
        q = T[:3, :3].T @ (p - T[:3, 3])
        Ts.append(T)
        zs.append(q[:2] / q[2])
    return Ts, zs


@pytest.mark.parametrize("n", [2, 3, 6])
def test_dlt_recovers_the_point_from_noiseless_views(n):
    rng = np.random.default_rng(n)
    p = rng.normal(0, 3, 3)
    Ts, zs = _views(rng, p, n)
    np.testing.assert_allclose(triangulate_dlt(Ts, zs), p, atol=1e-9)


def test_dlt_error_scales_with_the_noise():
    rng = np.random.default_rng(9)
    errs = {}
    for sigma in (1e-4, 1e-3):
        e = []
        for _ in range(50):
            p = rng.normal(0, 3, 3)
            Ts, zs = _views(rng, p, 4)
            e.append(np.linalg.norm(triangulate_dlt(Ts, [z + rng.normal(0, sigma, 2) for z in zs]) - p))
        errs[sigma] = np.median(e)
    assert errs[1e-4] < 0.01 and 5 < errs[1e-3] / errs[1e-4] < 20      # linear in the noise


def test_dlt_of_parallel_rays_is_not_finite():
    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, 3] = [1.0, 0.0, 0.0]
    z = np.array([0.0, 0.0])                              # both look straight ahead: the point is at infinity
    assert not np.all(np.isfinite(triangulate_dlt([T0, T1], [z, z])))


def test_ray_angle_between_first_and_last_observation():
    T0, T1 = np.eye(4), np.eye(4)
    assert ray_angle_deg([T0, T1], [np.zeros(2), np.array([1.0, 0.0])]) == pytest.approx(45.0, abs=1e-12)
    R = se3_exp(np.array([0, 0.3, 0, 0, 0, 0]))           # a camera turned 0.3 rad about y, same ray in its frame
    assert ray_angle_deg([T0, np.eye(4), R], [np.zeros(2), np.ones(2), np.zeros(2)]) == pytest.approx(np.degrees(0.3))
    assert ray_angle_deg([T0, T1], [np.zeros(2), np.zeros(2)]) == 0.0
