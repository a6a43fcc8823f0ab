"""IMU synthesis: GTSAM preintegration of noiseless readings reproduces the truth; noise statistics."""

import gtsam
import numpy as np
import pytest

from fejgraph import data
from fejgraph.errors import TimestampError
from sims.imu_synth import ImuNoise, imu_times, synthesize_imu
from sims.trajectory import SplineTrajectory

GORE = data.path("gore")
RATE, SPF = 400.0, 40  # 400 Hz IMU, 10 Hz camera


def _trajectories():
    out = [("builtin", SplineTrajectory.builtin(duration_s=12.0), 1.0)]
    out.append(("gore", SplineTrajectory.from_tum(GORE), 60.0))  # a turning stretch
    return out


def _preintegration_residuals(tr, t0, n_frames):
    times = imu_times(t0, SPF * n_frames, RATE)
    imu = synthesize_imu(tr, times)
    params = ImuNoise().preintegration_params(9.81)
    res = []
    for f in range(n_frames):
        lo, hi = SPF * f, SPF * (f + 1)
        pim = imu.integrate(gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias()), lo, hi)
        Ri, pi = tr.pose(times[lo])
        Rj, pj = tr.pose(times[hi])
        pred = pim.predict(gtsam.NavState(gtsam.Rot3(Ri), pi, tr.velocity(times[lo])), gtsam.imuBias.ConstantBias())
        e_rot = np.linalg.norm(gtsam.Rot3.Logmap(pred.attitude().between(gtsam.Rot3(Rj))))
        e_pos = pred.position() - pj
        e_vel = np.linalg.norm(pred.velocity() - tr.velocity(times[hi]))
        # closed form of the trapezoidal position error: dt^2/12 (a_j - a_i)
        e_pos_model = (1 / RATE) ** 2 / 12 * (tr.acceleration(times[hi]) - tr.acceleration(times[lo]))
        res.append((e_rot, np.linalg.norm(e_pos), e_vel, np.linalg.norm(e_pos - e_pos_model)))
    return np.max(res, axis=0)


@pytest.mark.parametrize("name, tr, t0", _trajectories(), ids=lambda x: x if isinstance(x, str) else "")
def test_noiseless_preintegration_reproduces_truth(name, tr, t0):
    e_rot, e_pos, e_vel, e_pos_unmodelled = _preintegration_residuals(tr, t0, n_frames=30)
    noise, T = ImuNoise(), SPF / RATE
    sig_rot = noise.gyro_noise * np.sqrt(T)  # white-noise attitude spread over one frame, 5e-5 rad
    sig_vel = noise.acc_noise * np.sqrt(T)  # 6e-4 m/s
    sig_pos = noise.acc_noise * T**1.5 / np.sqrt(3)  # 4e-5 m
    print(f"\n{name}: max over 30 frames: rot {e_rot:.2e} rad, vel {e_vel:.2e} m/s, pos {e_pos:.2e} m "
          f"(beyond dt^2/12 da: {e_pos_unmodelled:.2e} m); noise over 0.1 s: "
          f"{sig_rot:.1e} rad, {sig_vel:.1e} m/s, {sig_pos:.1e} m")
    assert e_rot < 1e-6 and e_rot < 1e-2 * sig_rot
    assert e_vel < 1e-6 and e_vel < 1e-2 * sig_vel
    assert e_pos < 0.15 * sig_pos
    assert e_pos_unmodelled < 1e-7


def test_noise_statistics_match_the_densities():
    tr = SplineTrajectory.builtin(duration_s=21.0)
    times = imu_times(0.0, 8000, RATE)
    noise = ImuNoise()
    clean = synthesize_imu(tr, times, bias_gyro0=(0.01, 0, 0))
    noisy = synthesize_imu(tr, times, noise=noise, rng=np.random.default_rng(7), bias_gyro0=(0.01, 0, 0))
    dt = 1 / RATE
    np.testing.assert_allclose(noisy.bias_gyro[0], [0.01, 0, 0])
    for white, bias, sig_w, sig_b in [
        (noisy.gyro - clean.gyro + clean.bias_gyro - noisy.bias_gyro, noisy.bias_gyro, noise.gyro_noise, noise.gyro_bias_walk),
        (noisy.acc - clean.acc + clean.bias_acc - noisy.bias_acc, noisy.bias_acc, noise.acc_noise, noise.acc_bias_walk),
    ]:
        assert white.std(axis=0) == pytest.approx(np.full(3, sig_w / np.sqrt(dt)), rel=0.04)
        assert np.abs(white.mean(axis=0)).max() < 4 * sig_w / np.sqrt(dt) / np.sqrt(white.shape[0])
        steps = np.diff(bias, axis=0)
        assert steps.std(axis=0) == pytest.approx(np.full(3, sig_b * np.sqrt(dt)), rel=0.04)


def test_seeded_determinism_and_noiseless_biases():
    tr = SplineTrajectory.builtin(duration_s=3.0)
    times = imu_times(0.5, 400, RATE)
    a = synthesize_imu(tr, times, noise=ImuNoise(), rng=np.random.default_rng(3))
    b = synthesize_imu(tr, times, noise=ImuNoise(), rng=np.random.default_rng(3))
    c = synthesize_imu(tr, times, noise=ImuNoise(), rng=np.random.default_rng(4))
    np.testing.assert_array_equal(a.gyro, b.gyro)
    np.testing.assert_array_equal(a.bias_acc, b.bias_acc)
    assert not np.array_equal(a.acc, c.acc)
    z = synthesize_imu(tr, times, bias_acc0=(0.1, 0.2, 0.3))
    assert len(z) == 400 and np.all(z.bias_acc == [0.1, 0.2, 0.3]) and np.all(z.bias_gyro == 0)
    np.testing.assert_allclose(z.dt, 1 / RATE, rtol=1e-9)
    with pytest.raises(ValueError):
        synthesize_imu(tr, times, noise=ImuNoise())  # no rng


def test_gtsam_params_carry_the_densities():
    n = ImuNoise()
    p = n.preintegration_params(9.81)
    np.testing.assert_allclose(p.n_gravity, [0, 0, -9.81])
    np.testing.assert_allclose(np.diag(p.getGyroscopeCovariance()), n.gyro_noise**2)
    np.testing.assert_allclose(np.diag(p.getAccelerometerCovariance()), n.acc_noise**2)
    np.testing.assert_allclose(np.diag(p.getBiasOmegaCovariance()), n.gyro_bias_walk**2)
    np.testing.assert_allclose(np.diag(p.getBiasAccCovariance()), n.acc_bias_walk**2)


@pytest.mark.parametrize("times", [
    [0.1, 0.1025, 0.1025, 0.105],  # repeated stamp
    [0.1, 0.1025, 0.1, 0.105],  # going back
    [0.1, 0.1025, 0.105, 0.1075, 0.1125, 0.115],  # gap of two steps
    [0.0, 0.0025, 0.005, np.nan],
    [50.0, 50.0025, 50.005],  # beyond the spline's end
])
def test_bad_times_raise(times):
    tr = SplineTrajectory.builtin(duration_s=3.0)
    with pytest.raises(TimestampError):
        synthesize_imu(tr, np.asarray(times))
