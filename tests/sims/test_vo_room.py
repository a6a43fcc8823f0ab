"""Tests of the VO room simulator (sims.vo_room)."""
from __future__ import annotations

import numpy as np
import pytest

from fejgraph.errors import CheiralityError, InvalidMeasurementError
from sims.vo_room import (VoRoomConfig, backproject_stereo, build_vo_room, camera_poses, project_mono,
                          project_stereo)

SHORT = 8.0  # [s]


@pytest.fixture(scope="module", params=["mono", "stereo"])
def ds(request):
    return build_vo_room(VoRoomConfig(camera=request.param, duration_s=SHORT), map_seed=3, noise_seed=4)


def _cat(ds, name):
    return np.concatenate([getattr(f, name) for f in ds.frames])


def test_defaults_follow_the_paper():
    cfg = VoRoomConfig()
    assert cfg.camera == "stereo" and cfg.frame_rate_hz == 5.0
    assert VoRoomConfig(camera="mono").frame_rate_hz == 10.0
    cm = cfg.camera_model
    assert cm.fx == cm.fy == 500.0 and cm.baseline == 0.12 and cm.sigma_px == 1.0
    assert np.isclose(cm.cx, 500.0 * np.tan(np.radians(22.5))) and cm.cx == cm.cy
    with pytest.raises(ValueError, match="speed_mps"):
        VoRoomConfig(speed_mps=3.0)
    with pytest.raises(ValueError, match="camera"):
        VoRoomConfig(camera="rgbd")


def test_determinism(ds):
    again = build_vo_room(ds.config, map_seed=3, noise_seed=4)
    np.testing.assert_array_equal(again.points_world, ds.points_world)
    np.testing.assert_array_equal(again.T_world_cam, ds.T_world_cam)
    for name in ("track_ids", "feature_ids", "z", "z_true"):
        np.testing.assert_array_equal(_cat(again, name), _cat(ds, name))


def test_map_and_noise_seeds_are_separate(ds):
    other_noise = build_vo_room(ds.config, map_seed=3, noise_seed=5)
    np.testing.assert_array_equal(other_noise.points_world, ds.points_world)
    for name in ("track_ids", "feature_ids", "z_true"):
        np.testing.assert_array_equal(_cat(other_noise, name), _cat(ds, name))
    assert not np.allclose(_cat(other_noise, "z"), _cat(ds, "z"))
    other_map = build_vo_room(ds.config, map_seed=4, noise_seed=4)
    assert not np.allclose(other_map.points_world, ds.points_world)


def test_map_lies_near_the_walls(ds):
    p, (Lx, Ly, H) = ds.points_world, ds.config.room_m
    gap = np.minimum(Lx / 2 - np.abs(p[:, 0]), Ly / 2 - np.abs(p[:, 1]))
    assert p.shape == (600, 3) and np.all(gap >= 0) and np.all(gap <= ds.config.wall_offset_m)
    assert np.all((p[:, 2] >= 0) & (p[:, 2] <= H))


def test_noise_statistics():
    for cam, sigma in (("mono", 1.0 / 500.0), ("stereo", 1.0)):
        d = build_vo_room(VoRoomConfig(camera=cam, duration_s=20.0), noise_seed=1)
        e = _cat(d, "z") - _cat(d, "z_true")
        assert e.shape[0] > 3000
        np.testing.assert_allclose(e.std(axis=0), sigma, rtol=0.05)
        np.testing.assert_allclose(e.mean(axis=0), 0.0, atol=0.1 * sigma)


def test_trajectory_speed_and_yaw_rate(ds):
    cfg, T, dt = ds.config, ds.T_world_cam, np.diff(ds.times)
    np.testing.assert_allclose(np.diff(ds.times), 1.0 / cfg.frame_rate_hz)
    chord = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    step = cfg.yaw_rate_rps * dt
    np.testing.assert_allclose(chord / dt, cfg.speed_mps * np.sinc(step / 2 / np.pi), rtol=1e-9)
    yaw = np.unwrap(np.arctan2(T[:, 1, 2], T[:, 0, 2]))  # heading of the optical axis
    np.testing.assert_allclose(np.diff(yaw) / dt, cfg.yaw_rate_rps, rtol=1e-9)
    np.testing.assert_allclose(T[:, 2, 3], cfg.height_m)
    np.testing.assert_allclose(np.linalg.norm(T[:, :2, 3], axis=1), cfg.radius_m)
    R = T[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R[:, :, 1], np.broadcast_to([0, 0, -1.0], (len(T), 3)))  # y_cam down
    radial = T[:, :3, 3] / np.linalg.norm(T[:, :3, 3])
    radial[:, 2] = 0
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    np.testing.assert_allclose(R[:, :, 2], radial, atol=1e-12)  # looks outward


def test_forward_camera_looks_along_the_velocity():
    d = build_vo_room(VoRoomConfig(camera_direction="forward", duration_s=2.0))
    vel = np.gradient(d.T_world_cam[:, :3, 3], d.times, axis=0)[1:-1]
    vel /= np.linalg.norm(vel, axis=1, keepdims=True)
    np.testing.assert_allclose(d.T_world_cam[1:-1, :3, 2], vel, atol=2e-2)


def test_observations_are_in_front_and_inside_the_image(ds):
    cfg, cm = ds.config, ds.camera_model
    for k, f in enumerate(ds.frames):
        p = ds.points_world[f.feature_ids]
        p_cam = (p - ds.T_world_cam[k, :3, 3]) @ ds.T_world_cam[k, :3, :3]
        assert np.all(p_cam[:, 2] > cfg.min_depth_m)
        if cfg.camera == "mono":
            np.testing.assert_allclose(project_mono(ds.T_world_cam[k], p), f.z_true, atol=1e-12)
            assert np.all(np.abs(f.z_true) <= np.tan(np.radians(cfg.fov_deg / 2)) + 1e-12)
        else:
            np.testing.assert_allclose(project_stereo(ds.T_world_cam[k], p, cm), f.z_true, atol=1e-9)
            assert np.all((f.z_true >= 0) & (f.z_true <= 2 * cm.cx + 1e-9))
            assert np.all(f.z_true[:, 0] - f.z_true[:, 1] >= cfg.min_disparity_px)
        assert f.z.shape == f.z_true.shape == (len(f.track_ids), 2 if cfg.camera == "mono" else 3)


def test_tracks(ds):
    max_len = ds.config.max_track_len
    frames_of, feature_of = {}, {}
    for k, f in enumerate(ds.frames):
        assert len(np.unique(f.track_ids)) == len(f.track_ids)
        assert len(np.unique(f.feature_ids)) == len(f.feature_ids)
        for t, j in zip(f.track_ids.tolist(), f.feature_ids.tolist()):
            frames_of.setdefault(t, []).append(k)
            assert feature_of.setdefault(t, j) == j  # one feature per track
    assert sorted(frames_of) == list(range(len(frames_of)))
    for t, ks in frames_of.items():
        assert ks == list(range(ks[0], ks[0] + len(ks)))  # consecutive frames
        assert len(ks) <= max_len
        assert ds.track_first_frame[t] == ks[0] and ds.track_lengths[t] == len(ks)
        assert ds.track_feature_ids[t] == feature_of[t]
    # tracks are maximal: one ends only when its feature leaves the view or it reaches max_track_len
    for t, ks in frames_of.items():
        if ks[-1] + 1 < ds.n_frames and len(ks) < max_len:
            assert feature_of[t] not in ds.frames[ks[-1] + 1].feature_ids


def test_max_track_len_cuts_tracks():
    d = build_vo_room(VoRoomConfig(camera="mono", duration_s=5.0, max_track_len=4))
    assert d.track_lengths.max() == 4
    k = d.track_first_frame[d.track_lengths == 4][0]
    j = d.track_feature_ids[d.track_lengths == 4][0]
    nxt = d.frames[k + 4]
    if j in nxt.feature_ids:  # the piece that follows is a new track of the same feature
        assert nxt.track_ids[nxt.feature_ids == j][0] != d.frames[k].track_ids[d.frames[k].feature_ids == j][0]


def test_backprojection_inverts_projection():
    cm = VoRoomConfig().camera_model
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-3, 3, 50), rng.uniform(1, 20, 50)])
    z = project_stereo(np.eye(4), p, cm)
    np.testing.assert_allclose(backproject_stereo(z, cm), p, rtol=1e-10)
    np.testing.assert_allclose(backproject_stereo(z[0], cm), p[0], rtol=1e-10)
    with pytest.raises(InvalidMeasurementError):
        backproject_stereo(np.array([100.0, 100.0, 50.0]), cm)
    with pytest.raises(InvalidMeasurementError):
        backproject_stereo(np.array([100.0, 101.0, 50.0]), cm)
    with pytest.raises(CheiralityError):
        project_mono(np.eye(4), np.array([0.0, 0.0, -1.0]))


@pytest.mark.parametrize("camera", ["mono", "stereo"])
def test_defaults_see_enough_features(camera):
    d = build_vo_room(VoRoomConfig(camera=camera))
    n_vis = np.array([len(f.track_ids) for f in d.frames])
    print(f"{camera}: {d.n_frames} frames, visible/frame mean {n_vis.mean():.1f} min {n_vis.min()}, "
          f"{len(d.track_lengths)} tracks, length mean {d.track_lengths.mean():.2f} max {d.track_lengths.max()}")
    assert n_vis.mean() > 10 and n_vis.min() > 0
    assert d.track_lengths.max() <= (16 if camera == "mono" else 8)


def test_stereo_model_matches_gtsam_and_mono_matches_pinhole():
    import gtsam

    d = build_vo_room(VoRoomConfig(duration_s=1.0))
    cm, k, f = d.camera_model, 3, d.frames[3]
    cam = gtsam.StereoCamera(d.pose3(k), cm.stereo_calibration())
    for j, z in zip(f.feature_ids[:5], f.z_true[:5]):
        s = cam.project(d.points_world[j])
        np.testing.assert_allclose([s.uL(), s.uR(), s.v()], z, atol=1e-9)
    pin = gtsam.PinholeCameraCal3_S2(d.pose3(k), gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(pin.project(d.points_world[f.feature_ids[0]]),
                               project_mono(d.T_world_cam[k], d.points_world[f.feature_ids[0]]), atol=1e-12)


def test_run_vo_keeps_the_steps_before_a_back_end_failure(breaking_at):
    from fejgraph.variants import Variant
    from sims.montecarlo import RunAborted
    from fejgraph.backends.vo import SmootherVoBackend
    from sims.vo_run import run_vo

    ds = build_vo_room(VoRoomConfig(camera="stereo", duration_s=2.0), map_seed=1, noise_seed=2)
    Breaks = breaking_at(SmootherVoBackend, 6)

    with pytest.raises(RunAborted, match=r"frame 6 of 11 \(t = 1.2 s\): UnderconstrainedError: synthetic") as e:
        run_vo(ds, Breaks(Variant.FEJ, ds.camera_model, False))
    part = e.value.partial
    assert len(part) == 6 and part.T_true.shape == (6, 4, 4)
    whole = run_vo(ds, SmootherVoBackend(Variant.FEJ, ds.camera_model, False))  # the same steps, unbroken
    np.testing.assert_array_equal(part.T_est, whole.T_est[:6])
    np.testing.assert_array_equal(part.P, whole.P[:6])
    np.testing.assert_array_equal(part.T_true, whole.T_true[:6])


def test_per_camera_defaults_and_options():
    from sims.vo_run import FrontEndParams

    assert VoRoomConfig(camera="mono").wall_offset_m == 3.0 and VoRoomConfig(camera="stereo").wall_offset_m == 0.5
    assert VoRoomConfig(camera="mono", wall_offset_m=1.0).wall_offset_m == 1.0
    with pytest.raises(ValueError, match="mono_scale"):
        FrontEndParams(mono_scale="metric")
    with pytest.raises(ValueError, match="camera_direction"):
        VoRoomConfig(camera_direction="up")
    T = camera_poses(VoRoomConfig(camera_direction="inward"), np.array([0.0, 1.0]))
    for Tk in T:  # looking at the circle's centre
        to_centre = -Tk[:3, 3] * np.array([1.0, 1.0, 0.0])
        np.testing.assert_allclose(Tk[:3, 2], to_centre / np.linalg.norm(to_centre), atol=1e-12)
