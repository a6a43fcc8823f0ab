"""VINS simulator: truth/IMU bookkeeping, observations, seeds, initial state, IMU consistency."""
from dataclasses import replace

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X

from fejgraph import data
from fejgraph.errors import TimestampError
from sims.imu_synth import ImuNoise
from sims.trajectory import SplineTrajectory
from sims.vins import VinsSimConfig, build_vins_sim

GORE = data.path("gore")
CFG = VinsSimConfig(duration_s=20.0)


@pytest.fixture(scope="module")
def traj():
    return SplineTrajectory.builtin(duration_s=25.0)


@pytest.fixture(scope="module")
def ds(traj):
    return build_vins_sim(traj, CFG, map_seed=1, noise_seed=2)


def _cam(ds, k):
    T = ds.config.T_imu_cam_matrix
    return ds.R_world_body[k] @ T[:3, :3], ds.p_world[k] + ds.R_world_body[k] @ T[:3, 3]


def test_frames_truth_and_imu_bookkeeping(ds, traj):
    K = ds.num_frames
    assert K == 201 and len(ds.frames) == K
    np.testing.assert_allclose(np.diff(ds.t_cam), 0.1, atol=1e-12)
    np.testing.assert_array_equal(np.diff(ds.imu_index), 40)
    np.testing.assert_array_equal(ds.t_cam, ds.imu.t[ds.imu_index])
    assert len(ds.imu) == ds.imu_index[-1] + 1
    R, p = traj.pose(ds.t_cam)
    np.testing.assert_array_equal(R, ds.R_world_body)
    np.testing.assert_array_equal(ds.v_world, traj.velocity(ds.t_cam))
    np.testing.assert_array_equal(ds.bias_acc, ds.imu.bias_acc[ds.imu_index])
    assert ds.features_world.shape == (ds.feature_spawn_frame.size, 3)
    with pytest.raises(ValueError):
        ds.p_world[0, 0] = 1.0  # read-only


def test_observations_project_inside_the_image(ds):
    c = ds.config
    counts = []
    for k, fr in enumerate(ds.frames):
        R_wc, p_wc = _cam(ds, k)
        p_c = (ds.features_world[fr.feature_ids] - p_wc) @ R_wc
        assert np.all(p_c[:, 2] > c.min_depth_m) and np.all(p_c[:, 2] <= c.max_depth_m + 1e-9)
        uv = np.stack([c.fx * p_c[:, 0] / p_c[:, 2] + c.cx, c.fy * p_c[:, 1] / p_c[:, 2] + c.cy], -1)
        np.testing.assert_allclose(fr.z_true, p_c[:, :2] / p_c[:, 2:], atol=1e-12)
        assert np.all((uv >= 0) & (uv < [c.width, c.height]))
        assert len(set(fr.feature_ids.tolist())) == fr.feature_ids.size
        assert np.all(ds.feature_spawn_frame[fr.feature_ids] <= k)
        counts.append(fr.feature_ids.size)
    assert min(counts) >= c.min_features  # topped up every frame
    err = np.concatenate([(fr.z - fr.z_true) * [c.fx, c.fy] for fr in ds.frames])  # pixel noise
    assert err.std() == pytest.approx(c.noise_px, rel=0.03)
    # tracks: every point is seen in the frame that spawned it, most more than once
    lengths = np.bincount(np.concatenate([fr.feature_ids for fr in ds.frames]))
    assert lengths.min() >= 1 and np.median(lengths) > 5


def test_spawned_points_lie_in_the_depth_range(ds):
    for k in (0, 50, 150):
        R_wc, p_wc = _cam(ds, k)
        new = np.flatnonzero(ds.feature_spawn_frame == k)
        z = ((ds.features_world[new] - p_wc) @ R_wc)[:, 2]
        assert np.all((z >= 5.0) & (z <= 7.0))
    assert np.sum(ds.feature_spawn_frame == 0) == ds.config.min_features


def test_determinism_and_seed_separation(traj, ds):
    same = build_vins_sim(traj, CFG, map_seed=1, noise_seed=2)
    np.testing.assert_array_equal(same.features_world, ds.features_world)
    np.testing.assert_array_equal(same.imu.acc, ds.imu.acc)
    np.testing.assert_array_equal(same.frames[77].z, ds.frames[77].z)
    np.testing.assert_array_equal(same.init.p_world, ds.init.p_world)

    other_noise = build_vins_sim(traj, CFG, map_seed=1, noise_seed=3)
    np.testing.assert_array_equal(other_noise.features_world, ds.features_world)
    for a, b in zip(other_noise.frames, ds.frames):
        np.testing.assert_array_equal(a.feature_ids, b.feature_ids)
        np.testing.assert_array_equal(a.z_true, b.z_true)
    assert not np.array_equal(other_noise.frames[5].z, ds.frames[5].z)
    assert not np.array_equal(other_noise.imu.gyro, ds.imu.gyro)
    assert not np.array_equal(other_noise.init.R_world_body, ds.init.R_world_body)

    other_map = build_vins_sim(traj, CFG, map_seed=9, noise_seed=2)
    assert not np.array_equal(other_map.features_world[:10], ds.features_world[:10])
    np.testing.assert_array_equal(other_map.imu.gyro, ds.imu.gyro)  # IMU depends on the noise seed only
    np.testing.assert_array_equal(other_map.init.v_world, ds.init.v_world)

    equal_seeds = build_vins_sim(traj, replace(CFG, duration_s=1.0), map_seed=5, noise_seed=5)
    assert equal_seeds.features_world.shape[0] >= 100  # separate streams even for equal seeds


def test_initial_perturbation_matches_its_prior(traj):
    cfg = replace(CFG, duration_s=0.2, min_features=1)
    chi2 = []
    for seed in range(150):
        d = build_vins_sim(traj, cfg, map_seed=0, noise_seed=seed)
        xi = d.init.pose3().localCoordinates(d.pose3(0))  # prior error at the truth, GTSAM chart
        e = np.r_[xi / d.init.pose_sigmas(), (d.v_world[0] - d.init.v_world) / d.init.sigma_vel,
                  (d.init.bias().vector() - d.bias(0).vector()) / d.init.bias_sigmas()]
        chi2.append(e @ e)
    assert np.mean(chi2) == pytest.approx(15.0, abs=1.2)  # 15 dof, std of the mean ~0.45


def test_noiseless_imu_with_biases_predicts_the_next_frame(traj):
    cfg = replace(CFG, duration_s=3.0, imu_noise=ImuNoise(0.0, 0.0, 0.0, 0.0),
                  bias_gyro0=(0.01, -0.02, 0.005), bias_acc0=(0.1, 0.05, -0.1))
    d = build_vins_sim(traj, cfg, map_seed=0, noise_seed=0)
    for k in range(d.num_frames - 1):
        pred = d.preintegrate(k, d.bias(k)).predict(d.navstate(k), d.bias(k))
        assert np.abs(pred.localCoordinates(d.navstate(k + 1))).max() < 1e-5


def test_imu_noise_is_consistent_with_gtsams_combined_factor(ds):
    # chi^2 of CombinedImuFactor at the true states: mean 15 if the synthesized noise
    # matches the densities GTSAM propagates (white noise and bias random walks)
    chi2 = []
    for k in range(ds.num_frames - 1):
        f = gtsam.CombinedImuFactor(X(0), V(0), X(1), V(1), B(0), B(1), ds.preintegrate(k, ds.bias(k)))
        v = gtsam.Values()
        v.insert(X(0), ds.pose3(k))
        v.insert(V(0), ds.v_world[k])
        v.insert(X(1), ds.pose3(k + 1))
        v.insert(V(1), ds.v_world[k + 1])
        v.insert(B(0), ds.bias(k))
        v.insert(B(1), ds.bias(k + 1))
        chi2.append(2.0 * f.error(v))
    assert np.mean(chi2) == pytest.approx(15.0, abs=1.6)  # 200 intervals: std of the mean ~0.4


def test_config_errors(traj):
    with pytest.raises(ValueError):
        build_vins_sim(traj, replace(CFG, cam_rate_hz=15.0))
    with pytest.raises(TimestampError):
        build_vins_sim(traj, replace(CFG, duration_s=30.0))


def test_gore_slice_runs():
    tr = SplineTrajectory.from_tum(GORE)
    d = build_vins_sim(tr, VinsSimConfig(start_s=100.0, duration_s=5.0), map_seed=0, noise_seed=0)
    assert d.num_frames == 51
    assert min(f.feature_ids.size for f in d.frames) >= 100
