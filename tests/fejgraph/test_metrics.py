"""Metrics: SE(3) log and pose errors against GTSAM, NEES definitions, chi-square band, summaries."""
import gtsam
import numpy as np
import pytest
from scipy import stats

from fejgraph.metrics import (RunRecord, chi2_band, nees, nees_pos_world, nees_rot, pose_errors, se3_log,
                              so3_log, summarize_runs)


def random_pose(rng, angle=None, scale=5.0) -> gtsam.Pose3:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    theta = rng.uniform(0, np.pi) if angle is None else angle
    return gtsam.Pose3(gtsam.Rot3.Expmap(theta * axis), rng.normal(size=3) * scale)


def random_spd(rng, sig_rot=0.01, sig_pos=0.05) -> np.ndarray:
    A = rng.normal(size=(6, 6)) * 0.3 + np.eye(6)
    C = A @ A.T
    d = np.sqrt(np.diag(C))
    C = C / np.outer(d, d)                       # correlation
    s = np.r_[np.full(3, sig_rot), np.full(3, sig_pos)]
    return C * np.outer(s, s)


def toy_record(rng, n=30, P_scale=1.0, run_index=0) -> RunRecord:
    """T_est = T_true Exp(-xi) with xi ~ N(0, P): xi = localCoordinates(T_est, T_true) exactly."""
    t = 0.1 * np.arange(n)
    T_true, T_est, P = np.zeros((n, 4, 4)), np.zeros((n, 4, 4)), np.zeros((n, 6, 6))
    for k in range(n):
        Tt = gtsam.Pose3(gtsam.Rot3.Rz(0.5 * t[k]), gtsam.Point3(4 * np.cos(t[k]), 4 * np.sin(t[k]), 1.0))
        Pk = random_spd(rng)
        xi = rng.multivariate_normal(np.zeros(6), Pk)
        T_true[k], T_est[k], P[k] = Tt.matrix(), Tt.compose(gtsam.Pose3.Expmap(-xi)).matrix(), Pk / P_scale
    return RunRecord(t, T_true, T_est, P, rng.uniform(1, 2, n), run_index=run_index)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 1e-3, 0.3, 2.0, 3.0, np.pi - 1e-4, np.pi - 1e-8])
def test_se3_log_matches_gtsam_logmap(angle):
    rng = np.random.default_rng(1)
    poses = [random_pose(rng, angle) for _ in range(16)]
    ours = se3_log(np.stack([p.matrix() for p in poses]))
    ref = np.stack([gtsam.Pose3.Logmap(p) for p in poses])
    np.testing.assert_allclose(ours, ref, atol=1e-8)
    np.testing.assert_allclose(so3_log(np.stack([p.rotation().matrix() for p in poses])), ref[:, :3], atol=1e-8)


def test_pose_errors_equal_local_coordinates_batched():
    rng = np.random.default_rng(2)
    A = [[random_pose(rng) for _ in range(5)] for _ in range(3)]
    B = [[random_pose(rng) for _ in range(5)] for _ in range(3)]
    xi = pose_errors(np.array([[a.matrix() for a in row] for row in A]),
                     np.array([[b.matrix() for b in row] for row in B]))
    assert xi.shape == (3, 5, 6)
    for i in range(3):
        for j in range(5):
            np.testing.assert_allclose(xi[i, j], A[i][j].localCoordinates(B[i][j]), atol=1e-8)


def test_nees_definitions():
    rng = np.random.default_rng(3)
    T_true = random_pose(rng)
    xi = np.r_[0.01, -0.02, 0.015, 0.05, 0.1, -0.03]
    T_est = T_true.compose(gtsam.Pose3.Expmap(-xi))
    P = random_spd(rng)
    e = pose_errors(T_est.matrix(), T_true.matrix())
    np.testing.assert_allclose(e, xi, atol=1e-12)
    np.testing.assert_allclose(nees(e, P), xi @ np.linalg.solve(P, xi), rtol=1e-12)
    np.testing.assert_allclose(nees_rot(e, P), xi[:3] @ np.linalg.solve(P[:3, :3], xi[:3]), rtol=1e-12)
    R = T_est.rotation().matrix()
    dp = T_true.translation() - T_est.translation()
    S = R @ P[3:, 3:] @ R.T
    e_pos = nees_pos_world(T_est.matrix(), T_true.matrix(), P)
    np.testing.assert_allclose(e_pos, dp @ np.linalg.solve(S, dp), rtol=1e-12)
    # dp = R V(w) v, so the world-frame NEES equals the body-chart one to first order only
    body = xi[3:] @ np.linalg.solve(P[3:, 3:], xi[3:])
    assert abs(e_pos - body) < 0.05 * body


def test_singular_covariance_gives_inf_for_that_step_only():
    P = np.tile(np.eye(6), (3, 1, 1))
    P[1] = 0.0
    np.testing.assert_array_equal(nees(np.ones((3, 6)), P), [6.0, np.inf, 6.0])


def test_chi2_band():
    lo, hi = chi2_band(6, 1)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 6)) and hi == pytest.approx(stats.chi2.ppf(0.975, 6))
    lo50, hi50 = chi2_band(6, 50)
    assert lo50 == pytest.approx(stats.chi2.ppf(0.025, 300) / 50) and lo < lo50 < 6 < hi50 < hi
    with pytest.raises(ValueError):
        chi2_band(0, 5)


def test_summary_of_consistent_and_overconfident_estimators():
    rng = np.random.default_rng(4)
    M, K, k = 20, 30, 9.0
    recs = [toy_record(rng, K, run_index=j) for j in range(M)]
    over = [RunRecord(r.t, r.T_true, r.T_est, r.P / k, r.step_ms) for r in recs]
    s, so = summarize_runs(recs), summarize_runs(over)
    # M K ANEES ~ chi2(6 M K) for independent steps
    lo, hi = chi2_band(6, M * K, 0.999)
    assert lo < s["anees"] < hi, s["anees"]
    lo3, hi3 = chi2_band(3, M * K, 0.999)
    assert lo3 < s["anees_rot"] < hi3 and lo3 < s["anees_pos"] < hi3
    for key in ("anees", "anees_rot", "anees_pos"):
        assert so[key] == pytest.approx(k * s[key], rel=1e-9)
    assert s["nees_t"].shape == (K,) and s["n_runs"] == M and not s["truncated"]
    assert s["band"]["nees"] == chi2_band(6, M)
    # RMSE by hand
    xi = pose_errors(np.stack([r.T_est for r in recs]), np.stack([r.T_true for r in recs]))
    ang = np.linalg.norm(xi[..., :3], axis=-1)
    np.testing.assert_allclose(s["rmse_rot_deg_t"], np.degrees(np.sqrt((ang**2).mean(0))))
    assert s["rmse_rot_deg"] == pytest.approx(np.degrees(np.sqrt((ang**2).mean())))
    dp = np.stack([r.T_true[:, :3, 3] - r.T_est[:, :3, 3] for r in recs])
    assert s["rmse_pos_m"] == pytest.approx(np.sqrt((dp**2).sum(-1).mean()))
    steps = np.concatenate([r.step_ms for r in recs])
    assert s["step_ms_median"] == pytest.approx(np.median(steps))
    assert s["step_ms_p95"] == pytest.approx(np.percentile(steps, 95))


def test_unequal_lengths_truncate_to_shortest():
    rng = np.random.default_rng(5)
    recs = [toy_record(rng, 12), toy_record(rng, 9), toy_record(rng, 15)]
    s = summarize_runs(recs)
    assert s["truncated"] and s["n_steps"] == 9 and s["lengths"] == [12, 9, 15]
    assert "truncated" in s["note"] and s["nees_t"].shape == (9,)
    with pytest.raises(ValueError):
        summarize_runs([])


def test_run_record_checks_shapes():
    with pytest.raises(ValueError, match="P"):
        RunRecord(np.arange(3.0), np.tile(np.eye(4), (3, 1, 1)), np.tile(np.eye(4), (3, 1, 1)),
                  np.tile(np.eye(6), (2, 1, 1)), np.ones(3))
