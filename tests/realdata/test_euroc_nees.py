"""Real-data NEES against a ground truth in the first-pose gauge (realdata.euroc_nees)."""
import gtsam
import numpy as np
import pytest

from realdata.euroc_nees import first_pose_gauge, nees_4dof, nees_series, nees_summary, yaw_of


def _pose(yaw, pitch, roll, p):
    return gtsam.Pose3(gtsam.Rot3.Ypr(yaw, pitch, roll), np.asarray(p, float)).matrix()


@pytest.fixture
def world():
    """A ground truth in the mocap world: first pose with yaw 0.7, roll/pitch 0.05/-0.03, at (3, -2, 1)."""
    T = np.stack([_pose(0.7 + 0.1 * k, -0.03 + 0.01 * k, 0.05, [3.0 + k, -2.0 + 0.5 * k, 1.0]) for k in range(5)])
    t = np.arange(5) * 0.05
    return t, T


def test_gauge_removes_position_and_yaw_keeps_roll_pitch(world):
    _, T = world
    G = first_pose_gauge(T)
    np.testing.assert_allclose(G[0, :3, 3], 0.0, atol=1e-12)
    assert yaw_of(G[0, :3, :3]) == pytest.approx(0.0, abs=1e-12)
    ypr0, ypr_g = gtsam.Rot3(T[0, :3, :3]).ypr(), gtsam.Rot3(G[0, :3, :3]).ypr()
    np.testing.assert_allclose(ypr_g[1:], ypr0[1:], atol=1e-12)          # pitch, roll kept
    # relative motion unchanged
    rel = lambda A: np.linalg.inv(A[0]) @ A[3]  # noqa: E731
    np.testing.assert_allclose(rel(G), rel(T), atol=1e-12)


def test_nees_zero_when_ground_truth_equals_estimate(world):
    t, T = world
    T_est = first_pose_gauge(T)                     # the estimator's frame: first pose at 0, yaw 0
    P = np.tile(np.diag([1e-4] * 3 + [1e-2] * 3), (5, 1, 1))
    s = nees_series(t, T_est, P, t, T)
    np.testing.assert_allclose(s["nees_6dof"], 0.0, atol=1e-18)
    np.testing.assert_allclose(s["nees_4dof"], 0.0, atol=1e-18)
    assert nees_summary(s)["nees_4dof"]["mean"] == pytest.approx(0.0, abs=1e-18)


def test_known_offset_gives_known_nees(world):
    t, T = world
    G = first_pose_gauge(T)
    d = np.array([0.1, -0.2, 0.3])                  # the estimate sits d (world) off the ground truth
    T_est = G.copy()
    T_est[1:, :3, 3] -= d                           # the first pose is the gauge: no offset there
    var_p = np.array([0.01, 0.04, 0.09])            # world-frame position variances
    P = np.zeros((5, 6, 6))
    for k in range(5):
        R = T_est[k, :3, :3]
        P[k, :3, :3] = np.eye(3) * 1e-4
        P[k, 3:, 3:] = R.T @ np.diag(var_p) @ R      # body chart: R^T S_world R
    want = float(np.sum(d ** 2 / var_p))             # 1 + 1 + 1 = 3
    s = nees_series(t, T_est, P, t, T)
    np.testing.assert_allclose(s["nees_6dof"], [0.0] + [want] * 4, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(s["nees_4dof"], [0.0] + [want] * 4, rtol=1e-9, atol=1e-18)
    # a yaw offset of 0.02 rad with yaw variance 1e-4 (and the position of the rotated pose kept) adds 4 to the 4-dof
    T_yaw = G.copy()
    Rz = gtsam.Rot3.Yaw(0.02).matrix()
    T_yaw[:, :3, :3] = Rz.T @ G[:, :3, :3]           # estimate = Rz^T R_gt: R_gt = R_est Exp(w), R_est w = 0.02 e_z
    Pz = np.zeros((5, 6, 6))
    for k in range(5):
        R = T_yaw[k, :3, :3]
        Pz[k, :3, :3] = R.T @ np.diag([1e-2, 1e-2, 1e-4]) @ R
        Pz[k, 3:, 3:] = np.eye(3)
    n4 = nees_4dof(T_yaw, np.array([gtsam.Pose3(a).localCoordinates(gtsam.Pose3(b))
                                    for a, b in zip(T_yaw, G)]), Pz)
    np.testing.assert_allclose(n4, 0.02 ** 2 / 1e-4, rtol=1e-6)


def test_gauge_near_pitch_90_deg():
    """EuRoC's IMU has x up (pitch ~90 deg): the yaw removed is the rotation about world z, not Euler yaw."""
    T = np.stack([_pose(0.7 + 0.05 * k, 1.5, 0.2 + 0.02 * k, [3.0 + k, -2.0, 1.0]) for k in range(5)])
    Rz = gtsam.Rot3.Yaw(-1.1).matrix()               # the estimator's world: yawed and shifted
    T_w_g = np.eye(4)
    T_w_g[:3, :3], T_w_g[:3, 3] = Rz, [-5.0, 4.0, 0.0]
    T_est = T_w_g @ T
    T_est[:, :3, 3] -= T_est[0, :3, 3]               # its first pose at the origin
    P = np.tile(np.diag([1e-4] * 3 + [1e-2] * 3), (5, 1, 1))
    s = nees_series(np.arange(5.0), T_est, P, np.arange(5.0), T)
    np.testing.assert_allclose(s["nees_6dof"], 0.0, atol=1e-12)
    np.testing.assert_allclose(s["nees_4dof"], 0.0, atol=1e-12)


def test_singular_covariance_steps_have_no_nees_and_are_counted(world):
    """A frozen pose (FIXED) reports zero covariance: no NEES at that step, counted, the others scored."""
    t, T = world
    T_est = first_pose_gauge(T)
    P = np.tile(np.diag([1e-4] * 3 + [1e-2] * 3), (5, 1, 1))
    P[2] = 0.0
    P[3, 0, 0] = np.nan
    s = nees_series(t, T_est, P, t, T)
    assert np.isnan(s["nees_6dof"][[2, 3]]).all() and np.isnan(s["nees_4dof"][[2, 3]]).all()
    np.testing.assert_allclose(s["nees_6dof"][[0, 1, 4]], 0.0, atol=1e-18)
    summary = nees_summary(s)
    assert summary["undefined"] == 2 and summary["n"] == 5
