"""EuRoC VIO front door (realdata.euroc_vio) on the first seconds of the wheel's replay CSV."""
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fejgraph import data
from fejgraph.io.eqvio_csv import read_eqvio_csv
from fejgraph.io.trajectory import read_tum
from realdata import euroc_run
from realdata.euroc_vio import (DATASHEET_NOISE, EurocVioParams, VioInputError, imu_noise, init_from_rest, run_vio,
                                vio_backend)

EUROC_GT = data.path("euroc-v1_01-gt")


@pytest.fixture(scope="module")
def data8():
    """The first 8 s: 5 s at rest, then the take-off."""
    return read_eqvio_csv(max_duration=8.0)


@pytest.fixture(scope="module")
def gt():
    return read_tum(EUROC_GT)


def test_fej_runs_on_a_slice_within_bound(data8, gt):
    s = euroc_run.run_euroc(data8, gt, ["fej"], ["keep", "cklam"], None, figures=False)
    for pol in ("keep", "cklam"):
        r = s["results"][f"fej/{pol}"]
        # measured 0.0033 m (keep) on this slice; the bound leaves a wide margin
        assert r["ate_pos_m"] < 0.05, (pol, r["ate_pos_m"])
        assert r["n_poses"] == len(data8.frames)
        fe = r["front_end"]
        assert fe["tested"] > 0 and fe["landmarks"] > 0 and fe["standstill_frames"] > 50
        assert fe["rejected_chi2"] + fe["rejected_depth"] == round(r["gated_fraction"] * fe["tested"])
        assert 0.0 <= r["gated_fraction"] < 0.5
        assert r["imu_noise"] == "eqf" and r["window"] == 10 and r["clones"] == 1
        # the observability monitor: one record per marginalization, FEJ at 0
        mon = r["spurious_information"]
        assert mon["marginalizations"] == r["backend"]["marginalizations"] - 1 > 0   # none before the first prior
        assert abs(mon["max"]) <= 1e-12


def test_fixed_runs_on_a_slice(data8, gt):
    assert set(euroc_run.VIO_VARIANT_NAMES) <= set(euroc_run.available_euroc_variants())  # registered on import
    s = euroc_run.run_euroc(data8, gt, ["fixed"], ["drop", "marg"], None, figures=False)
    for pol in ("drop", "marg"):
        r = s["results"][f"fixed/{pol}"]
        assert r["variant"] == "fixed" and r["n_poses"] == len(data8.frames)
        assert np.isfinite(r["ate_pos_m"]) and r["ate_pos_m"] < 0.5, (pol, r["ate_pos_m"])
        assert r["backend"]["marginalizations"] > 0 and r["cpu_s"] > 0


def test_backend_variant_keyword():
    from fejgraph.variants import Variant
    from fejgraph.backends.vins import SmootherVinsBackend, VinsCamera

    cam = VinsCamera(np.eye(4), np.array([1e-3, 1e-3]))
    assert SmootherVinsBackend("fej", "keep", cam).variant is Variant.FEJ
    assert SmootherVinsBackend("standard", "keep", cam).variant is Variant.STANDARD
    be = SmootherVinsBackend("fixed", "marg", cam)
    assert be.variant is Variant.FIXED and be.smoother.variant is Variant.FIXED
    assert SmootherVinsBackend(Variant.STANDARD, "keep", cam).variant is Variant.STANDARD
    with pytest.raises(TypeError, match="not a bool"):
        SmootherVinsBackend(True, "keep", cam)
    with pytest.raises(ValueError, match="fej, standard or fixed"):
        SmootherVinsBackend("batch", "keep", cam)


def test_online_poses_are_finite_and_deterministic(data8):
    p = EurocVioParams()
    sigma = 1.0 / np.array([data8.intrinsics.fx, data8.intrinsics.fy])
    runs = [run_vio(data8, vio_backend("fej", "drop", data8.T_imu_cam, sigma, p.window, p.clones), p)
            for _ in range(2)]
    assert np.all(np.isfinite(runs[0].T))
    np.testing.assert_array_equal(runs[0].T, runs[1].T)
    assert runs[0].stats == runs[1].stats


def test_init_from_rest_is_gravity_aligned(data8, gt):
    init = init_from_rest(data8.imu, data8.t0)
    g_body = init.R_world_body.T @ np.array([0.0, 0.0, 1.0])  # "up" in the body frame
    a = init.acc_mean / np.linalg.norm(init.acc_mean)
    assert np.degrees(np.arccos(np.clip(g_body @ a, -1, 1))) < 1e-6  # exactly the mean specific force
    assert Rotation.from_matrix(init.R_world_body).as_euler("ZYX")[0] == pytest.approx(0.0, abs=1e-9)  # yaw 0
    # against the Vicon ground truth (world z up): tilt within 1 deg
    R_gt = Rotation.from_quat(gt.quats_xyzw[np.argmin(abs(gt.stamps - data8.t0))]).as_matrix()
    up_gt = R_gt.T @ np.array([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(np.clip(up_gt @ g_body, -1, 1))) < 1.0
    # the accelerometer bias takes the magnitude mismatch, along gravity only
    assert np.linalg.norm(np.cross(init.bias_acc, a)) < 1e-9
    assert init.bias_gyro == pytest.approx(data8.imu.gyro[data8.imu.t <= data8.t0 + 1].mean(axis=0))


def test_init_synthetic_tilt():
    R = Rotation.from_euler("ZYX", [0.0, 0.3, -2.0]).as_matrix()
    n = 200
    f = R.T @ np.array([0.0, 0.0, 9.81])
    imu = type("Imu", (), {"t": np.arange(n) * 0.005, "acc": np.tile(f, (n, 1)),
                           "gyro": np.tile([0.01, -0.02, 0.03], (n, 1))})
    init = init_from_rest(imu, 0.0, init_s=0.9)
    np.testing.assert_allclose(init.R_world_body, R, atol=1e-12)
    np.testing.assert_allclose(init.bias_gyro, [0.01, -0.02, 0.03])
    np.testing.assert_allclose(init.bias_acc, 0.0, atol=1e-12)


def test_too_short_or_moving_input_names_the_cause(data8):
    short = read_eqvio_csv(max_duration=0.5)
    p = EurocVioParams()
    sigma = 1.0 / np.array([short.intrinsics.fx, short.intrinsics.fy])
    with pytest.raises(VioInputError, match="too short to initialize from rest"):
        run_vio(short, vio_backend("fej", "keep", short.T_imu_cam, sigma, 10, 1), p)
    moving = replace(data8, imu=replace(data8.imu, acc=data8.imu.acc * 1.5))
    with pytest.raises(VioInputError, match="not at rest"):
        run_vio(moving, vio_backend("fej", "keep", moving.T_imu_cam, sigma, 10, 1), p)
    no_frames = replace(data8, frames=data8.frames[:1])
    with pytest.raises(VioInputError, match="camera frame"):
        run_vio(no_frames, vio_backend("fej", "keep", no_frames.T_imu_cam, sigma, 10, 1), p)


def test_imu_noise_source(data8):
    noise, src = imu_noise(data8, "eqf")
    assert src == "eqf" and noise["gyro"] == pytest.approx(np.sqrt(data8.eqf_params["eqf.input_var_gyr"]))
    assert imu_noise(data8, "datasheet") == (DATASHEET_NOISE, "datasheet")
    assert imu_noise(replace(data8, eqf_params={}), "eqf") == (DATASHEET_NOISE, "datasheet")
