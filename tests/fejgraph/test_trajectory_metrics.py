"""ATE / RPE / alignment / association; SE(3) ATE checked against evo's APE on the same TUM files."""
import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fejgraph import data
from fejgraph.errors import InvalidMeasurementError, TimestampError
from fejgraph.io import Trajectory, read_tum, write_tum
from fejgraph.trajectory_metrics import (Alignment, align_pos_yaw, align_se3, aligned_pose_errors, associate, ate,
                                         rpe)

EUROC_GT = data.path("euroc-v1_01-gt")


@pytest.fixture(scope="module")
def gt() -> Trajectory:
    return read_tum(EUROC_GT)


def transformed(tr: Trajectory, R: np.ndarray, t: np.ndarray, dt: float = 0.0) -> Trajectory:
    """``T' = [R | t] T`` for every pose."""
    q = (Rotation.from_matrix(R) * Rotation.from_quat(tr.quats_xyzw)).as_quat()
    return Trajectory(tr.stamps + dt, tr.positions @ R.T + t, q)


def perturbed(tr: Trajectory, seed: int = 1) -> Trajectory:
    """A rigidly moved copy with position noise (random walk + white) and rotation noise."""
    rng = np.random.default_rng(seed)
    n = len(tr)
    p = tr.positions + np.cumsum(rng.normal(0, 0.002, (n, 3)), 0) + rng.normal(0, 0.01, (n, 3))
    dq = Rotation.from_rotvec(rng.normal(0, 0.02, (n, 3)))
    noisy = Trajectory(tr.stamps + rng.uniform(-2e-3, 2e-3, n), p, (Rotation.from_quat(tr.quats_xyzw) * dq).as_quat())
    return transformed(noisy, Rotation.from_euler("zyx", [0.7, 0.1, -0.2]).as_matrix(), np.array([3.0, -1.0, 0.5]))


def test_se3_ate_equals_evo_ape(gt, tmp_path):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    est_path, ref_path = tmp_path / "est.txt", tmp_path / "ref.txt"
    write_tum(est_path, perturbed(gt))
    write_tum(ref_path, gt)
    ours = ate(read_tum(est_path), read_tum(ref_path), Alignment.SE3)

    ref = file_interface.read_tum_trajectory_file(str(ref_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
    est_aligned = copy.deepcopy(est)
    est_aligned.align(ref, correct_scale=False)
    for relation, value, errors in [
        (metrics.PoseRelation.translation_part, ours.pos_rmse_m, ours.pos_errors_m),
        (metrics.PoseRelation.rotation_angle_deg, ours.rot_rmse_deg, ours.rot_errors_deg),
    ]:
        ape = metrics.APE(relation)
        ape.process_data((ref, est_aligned))
        assert len(ape.error) == len(errors) == len(gt)
        assert value == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
        np.testing.assert_allclose(errors, ape.error, atol=1e-6)
    assert 0.01 < ours.pos_rmse_m < 0.5 and 0.5 < ours.rot_rmse_deg < 3.0  # a real, non-trivial error


def test_se3_recovers_rigid_transform(gt):
    R = Rotation.from_euler("xyz", [0.3, -0.4, 1.2]).as_matrix()
    t = np.array([1.0, 2.0, -3.0])
    est = transformed(gt, R.T, -R.T @ t)  # est = T^-1 * ref, so the alignment is T
    R_hat, t_hat = align_se3(est.positions, gt.positions)
    np.testing.assert_allclose(R_hat, R, atol=1e-9)
    np.testing.assert_allclose(t_hat, t, atol=1e-9)
    res = ate(est, gt, Alignment.SE3)
    assert res.pos_rmse_m < 1e-9 and res.rot_rmse_deg < 1e-6 and res.alignment is Alignment.SE3


def test_pos_yaw_recovers_yaw_and_translation(gt):
    R = Rotation.from_euler("z", 2.1).as_matrix()
    t = np.array([-0.5, 4.0, 0.25])
    est = transformed(gt, R.T, -R.T @ t)
    R_hat, t_hat = align_pos_yaw(est.positions, gt.positions)
    np.testing.assert_allclose(R_hat, R, atol=1e-12)
    np.testing.assert_allclose(t_hat, t, atol=1e-12)
    res = ate(est, gt, Alignment.POS_YAW)
    assert res.pos_rmse_m < 1e-10 and res.rot_rmse_deg < 1e-6
    assert ate(est, gt, Alignment.NONE).pos_rmse_m > 1.0


def test_pos_yaw_cannot_undo_tilt(gt):
    R = Rotation.from_euler("x", 0.2).as_matrix()
    est = transformed(gt, R, np.zeros(3))
    # angle(R_z(a) R_x(0.2)) >= 0.2 rad for every yaw a: a yaw cannot hide a tilt
    assert ate(est, gt, Alignment.POS_YAW).rot_rmse_deg >= np.degrees(0.2) - 1e-9
    assert ate(est, gt, Alignment.SE3).rot_rmse_deg < 1e-6


def test_rpe_self_zero_and_rigid_invariant(gt):
    res = rpe(gt, gt, delta_m=1.0)
    assert res.trans_rmse_m == 0.0 and res.rot_rmse_deg < 1e-6 and len(res.pairs) > 100
    s = np.r_[0, np.cumsum(np.linalg.norm(np.diff(gt.positions, axis=0), axis=1))]
    i, j = res.pairs.T
    assert np.all(s[j] - s[i] >= 1.0) and np.all(s[j - 1] - s[i] < 1.0)  # first pose beyond delta
    moved = transformed(gt, Rotation.from_euler("z", 1.0).as_matrix(), np.array([5.0, 0, 0]))
    r2 = rpe(moved, gt, delta_m=1.0)
    assert r2.trans_rmse_m < 1e-9 and r2.rot_rmse_deg < 1e-6
    assert rpe(perturbed(gt), gt, delta_m=1.0).trans_rmse_m > 0.01
    with pytest.raises(InvalidMeasurementError, match="shorter"):
        rpe(gt, gt, delta_m=1e4)


def test_associate_nearest_unique():
    a = np.array([0.0, 0.1, 0.104, 0.2, 0.5])
    b = np.array([0.001, 0.103, 0.3, 0.505])
    ia, ib = associate(a, b, max_dt=0.01)
    np.testing.assert_array_equal(ia, [0, 2, 4])  # 0.1 and 0.104 both want 0.103: the closer (0.104) wins
    np.testing.assert_array_equal(ib, [0, 1, 3])
    ia, ib = associate(a, b, max_dt=0.0015)
    np.testing.assert_array_equal(ia, [0, 2])
    with pytest.raises(TimestampError):
        associate(a[::-1], b)
    with pytest.raises(TimestampError):
        ate(Trajectory([0.0], [[0, 0, 0]], [[0, 0, 0, 1]]), Trajectory([5.0], [[0, 0, 0]], [[0, 0, 0, 1]]))


def test_degenerate_alignment_raises():
    P = np.c_[np.linspace(0, 1, 10), np.zeros(10), np.zeros(10)]
    with pytest.raises(InvalidMeasurementError, match="collinear"):
        align_se3(P, P)
    with pytest.raises(InvalidMeasurementError, match="horizontal"):
        align_pos_yaw(P[:, [1, 2, 0]], P[:, [1, 2, 0]])


def _helix_poses(n: int = 200) -> np.ndarray:
    """(n, 4, 4) poses on a climbing helix, body x along the path, with a small roll wobble."""
    s = np.linspace(0.0, 4.0 * np.pi, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = np.c_[3.0 * np.cos(s), 3.0 * np.sin(s), 0.2 * s]
    T[:, :3, :3] = Rotation.from_euler("zx", np.c_[s + np.pi / 2, 0.1 * np.sin(3 * s)]).as_matrix()
    return T


@pytest.mark.parametrize("alignment", list(Alignment))
def test_aligned_pose_errors_match_ate_on_the_same_poses(alignment):
    T_ref = _helix_poses()
    rng = np.random.default_rng(3)
    T_est = T_ref.copy()
    T_est[:, :3, 3] += np.cumsum(rng.normal(0, 0.01, (len(T_ref), 3)), 0)
    T_est[:, :3, :3] = T_ref[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.01, (len(T_ref), 3))).as_matrix()
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = Rotation.from_euler("zyx", [0.4, 0.05, -0.03]).as_matrix(), [1.0, -2.0, 0.3]
    T_est = G @ T_est

    def seq(T):
        return Trajectory(np.arange(len(T)) * 0.1, T[:, :3, 3], Rotation.from_matrix(T[:, :3, :3]).as_quat())

    rot, pos = aligned_pose_errors(T_est, T_ref, alignment)
    res = ate(seq(T_est), seq(T_ref), alignment)
    np.testing.assert_allclose(pos, res.pos_errors_m, atol=1e-12)
    np.testing.assert_allclose(rot, res.rot_errors_deg, atol=1e-7)


def test_aligned_pose_errors_remove_exactly_a_yaw_and_translation_offset():
    T_ref = _helix_poses()
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = Rotation.from_euler("z", 0.017).as_matrix(), [0.05, -0.05, 0.05]
    rot, pos = aligned_pose_errors(G @ T_ref, T_ref, Alignment.POS_YAW)
    assert rot.max() < 1e-6 and pos.max() < 1e-10
    rot0, pos0 = aligned_pose_errors(G @ T_ref, T_ref, Alignment.NONE)
    np.testing.assert_allclose(rot0, np.degrees(0.017), rtol=1e-9)
    assert pos0.min() > 0.05


def test_aligned_pose_errors_reject_mismatched_shapes():
    T = _helix_poses(10)
    with pytest.raises(ValueError, match="expected \\(n, 4, 4\\)"):
        aligned_pose_errors(T, T[:9])
    with pytest.raises(ValueError, match="expected \\(n, 4, 4\\)"):
        aligned_pose_errors(T[:, :3, :3], T[:, :3, :3])
