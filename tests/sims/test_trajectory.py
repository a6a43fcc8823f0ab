"""SplineTrajectory: SO(3) helpers, interpolation, analytic derivatives, TUM reading."""

import numpy as np
import pytest

from fejgraph import data
from fejgraph.errors import DataFormatError, TimestampError
from sims.trajectory import SplineTrajectory, so3_exp, so3_log

GORE = data.path("gore")


@pytest.fixture(scope="module")
def builtin():
    return SplineTrajectory.builtin(duration_s=60.0)


@pytest.fixture(scope="module")
def gore():
    return SplineTrajectory.from_tum(GORE)


def _interior_times(tr, n=400, seed=0, knot_clearance=2e-3):
    """Random times at least ``knot_clearance`` from any knot (the jerk jumps at knots)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(tr.start + 1e-2, tr.end - 1e-2, 3 * n)
    u = np.mod(t - tr.t0, tr.dt)
    return t[(u > knot_clearance) & (u < tr.dt - knot_clearance)][:n]


def test_so3_exp_log_round_trip():
    rng = np.random.default_rng(1)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.r_[rng.uniform(0, np.pi - 1e-6, 280), np.full(10, 1e-9), np.full(10, 1e-5)]
    phi = axes * angles[:, None]
    R = so3_exp(phi)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    np.testing.assert_allclose(so3_log(R), phi, atol=1e-12)


def test_builtin_range_and_speed(builtin):
    assert builtin.start == pytest.approx(0.0, abs=1e-12)
    assert builtin.end == pytest.approx(60.0, abs=1e-9)
    speed = np.linalg.norm(builtin.velocity(np.linspace(0, 60, 6001)), axis=1)
    assert 1.0 < speed.min() and speed.max() < 2.3
    assert speed.mean() == pytest.approx(1.5, abs=0.1)


def test_spline_stays_close_to_its_control_poses(builtin):
    # B-spline approximation: at knot i the spline is (c_{i-1} + 4 c_i + c_{i+1})/6, about dt^2 |a|/6 off
    k = np.arange(2, builtin.R_ctrl.shape[0] - 2)
    R, p = builtin.pose(builtin.t0 + k * builtin.dt)
    dp = np.linalg.norm(p - builtin.p_ctrl[k], axis=1)
    dth = np.linalg.norm(so3_log(np.swapaxes(builtin.R_ctrl[k], -1, -2) @ R), axis=1)
    a_max = np.linalg.norm(builtin.acceleration(builtin.t0 + k * builtin.dt), axis=1).max()
    assert dp.max() < 1.2 * builtin.dt**2 * a_max / 6 + 1e-9
    assert dp.max() < 5e-3 and dth.max() < 2e-3


def test_from_poses_reproduces_input_samples(builtin):
    t = np.arange(0.0, 30.0, 0.05)  # 20 Hz samples of a smooth path
    R, p = builtin.pose(t)
    tr = SplineTrajectory.from_poses(t, R, p)
    tq = np.arange(tr.start, tr.end, 0.05)
    R1, p1 = tr.pose(tq)
    R0, p0 = builtin.pose(tq)
    assert np.abs(p1 - p0).max() < 5e-3
    assert np.linalg.norm(so3_log(np.swapaxes(R0, -1, -2) @ R1), axis=1).max() < 2e-3


@pytest.mark.parametrize("which", ["builtin", "gore"])
def test_analytic_derivatives_match_finite_differences(which, request):
    tr = request.getfixturevalue(which)
    t = _interior_times(tr)
    h = 1e-5
    (Rm, pm), (Rp, pp) = tr.pose(t - h), tr.pose(t + h)
    v, a, w = tr.velocity(t), tr.acceleration(t), tr.angular_velocity_body(t)
    np.testing.assert_allclose((pp - pm) / (2 * h), v, atol=1e-7)
    np.testing.assert_allclose((tr.velocity(t + h) - tr.velocity(t - h)) / (2 * h), a, atol=1e-6)
    w_fd = so3_log(np.swapaxes(Rm, -1, -2) @ Rp) / (2 * h)
    np.testing.assert_allclose(w_fd, w, atol=1e-7)
    h2 = 1e-3  # second difference of the position itself
    p0 = tr.pose(t)[1]
    np.testing.assert_allclose((tr.pose(t + h2)[1] - 2 * p0 + tr.pose(t - h2)[1]) / h2**2, a, atol=5e-5)


def test_c2_across_knots_and_scalar_queries(builtin):
    tk = builtin.t0 + builtin.dt * np.arange(3, 50)
    eps = 1e-9
    for f in (builtin.velocity, builtin.acceleration, builtin.angular_velocity_body):
        np.testing.assert_allclose(f(tk - eps), f(tk + eps), atol=1e-6)
    R, p = builtin.pose(12.34)
    Rv, pv = builtin.pose(np.array([12.34]))
    assert R.shape == (3, 3) and p.shape == (3,)
    np.testing.assert_array_equal(R, Rv[0])
    np.testing.assert_array_equal(builtin.velocity(12.34), builtin.velocity(np.array([12.34]))[0])


def test_out_of_range_raises(builtin):
    with pytest.raises(TimestampError):
        builtin.pose(builtin.end + 0.01)
    with pytest.raises(TimestampError):
        builtin.velocity(np.array([0.5, builtin.start - 0.1]))


def test_gore_loads_with_its_mean_speed(gore):
    assert gore.time_origin == pytest.approx(1521753105.031429, abs=1e-6)
    assert gore.end - gore.start == pytest.approx(172.0, abs=0.3)
    t = np.arange(gore.start, gore.end, 0.01)
    assert np.linalg.norm(gore.velocity(t), axis=1).mean() == pytest.approx(1.32, rel=0.03)


def _write(tmp_path, text):
    f = tmp_path / "traj.txt"
    f.write_text(text)
    return f


def test_tum_reader_accepts_comments_and_extra_columns(tmp_path):
    rows = ["# timestamp tx ty tz qx qy qz qw", ""]
    for k in range(12):
        th = 0.1 * k
        rows.append(f"{100 + 0.1 * k:.3f} {k * 0.1} 0 0 0 0 {np.sin(th / 2)} {np.cos(th / 2)} 0 0 0  # note")
    tr = SplineTrajectory.from_tum(_write(tmp_path, "\n".join(rows)))
    assert tr.time_origin == pytest.approx(100.0)
    np.testing.assert_allclose(tr.velocity(0.5), [1.0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(tr.angular_velocity_body(0.5), [0, 0, 1.0], atol=1e-9)


@pytest.mark.parametrize("bad_line, field", [
    ("1.2 0 0 0 0 0 0", "qw"),  # 7 columns: the first missing one
    ("1.2 0 0 x 0 0 0 1", "tz"),
    ("1.2 0 0 0 0 0 0 nan", "qw"),
    ("1.2 0 0 0 0 0 0 2", "qx qy qz qw"),  # not a unit quaternion
    ("1.0 0 0 0 0 0 0 1", "timestamp"),  # not after the previous stamp
])
def test_tum_reader_names_line_and_field(tmp_path, bad_line, field):
    f = _write(tmp_path, f"1.0 0 0 0 0 0 0 1\n1.1 0 0 0 0 0 0 1\n{bad_line}\n")
    with pytest.raises(DataFormatError) as e:
        SplineTrajectory.from_tum(f)
    assert e.value.line == 3 and e.value.field == field and str(f) in str(e.value)
