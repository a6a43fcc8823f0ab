"""Typed errors: every listed bad input raises a fejgraph error whose message names
the key, factor, file, line or field at fault. Cases already covered elsewhere are only referenced:
TUM / EuRoC / KITTI-pose loaders (tests/fejgraph/io/test_io_trajectory.py: missing column, bad number, non-finite,
quaternion norm, non-increasing time), eqvio / KITTI-VO truncated lines and bad numbers
(tests/fejgraph/io/test_io_datasets.py), and the loader fuzz tests there.
"""
from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from fejgraph import errors as E
from fejgraph.errors import (CheiralityError, DataFormatError, DuplicateKeyError, FejgraphError,
                             InvalidMeasurementError, MarginalizedKeyError, TimestampError, TriangulationError,
                             UnderconstrainedError, UnknownKeyError)
from fejgraph.io import eqvio_example_path, kitti_vo_example_paths, read_eqvio_csv, read_kitti_vo
from fejgraph.policies import keep_marginalize
from fejgraph.robust import robust_kernel
from fejgraph.engine import Smoother
from fejgraph.variants import Variant
from sims.imu_synth import synthesize_imu
from sims.trajectory import SplineTrajectory
from sims.vo_room import CameraModel, backproject_stereo, project_mono, project_stereo
from sims.vo_run import triangulate

CAL = gtsam.Cal3_S2Stereo(500.0, 500.0, 0.0, 200.0, 200.0, 0.12)
UNIT = gtsam.noiseModel.Isotropic.Sigma(3, 1.0)


def small_smoother() -> Smoother:
    """x0 at the origin looking down +z with a prior, x1 0.3 m to the side, l0/l1 5 m ahead."""
    sm = Smoother(Variant.FEJ)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    v.insert(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([0.3, 0.0, 0.0])))
    v.insert(L(0), np.array([0.5, 0.2, 5.0]))
    v.insert(L(1), np.array([-0.4, -0.1, 6.0]))
    sm.insert(v)
    sm.add_factors([gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-3))])
    return sm


def insert(sm, key, value) -> None:
    v = gtsam.Values()
    v.insert(key, value)
    sm.insert(v)


def stereo(sm, pose, lm, z=None):
    """GTSAM's stereo factor of ``pose`` on ``lm``; ``z`` default: the exact projection at the estimate."""
    if z is None:
        z = gtsam.StereoCamera(sm.values.atPose3(pose), CAL).project(sm.values.atPoint3(lm))
    return gtsam.GenericStereoFactor3D(z, UNIT, pose, lm, CAL)


def test_every_error_is_a_fejgraph_error():
    for name in ("InvalidMeasurementError", "CheiralityError", "UnknownKeyError", "DuplicateKeyError",
                 "MarginalizedKeyError", "MissingTimestampError", "UnderconstrainedError", "TriangulationError",
                 "TimestampError", "DataFormatError"):
        assert issubclass(getattr(E, name), FejgraphError)
    assert issubclass(CheiralityError, InvalidMeasurementError) and issubclass(MarginalizedKeyError, UnknownKeyError)
    assert str(UnknownKeyError("key l3 has no value")) == "key l3 has no value"  # no KeyError quoting


# ---------------------------------------------------------------------------- NaN / inf
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_measurement_names_factor_and_keys(bad):
    sm = small_smoother()
    sm.add_factors([stereo(sm, X(0), L(0)), stereo(sm, X(1), L(1), gtsam.StereoPoint2(210.0, 200.0, bad))])
    before = gtsam.Values(sm.values)
    with pytest.raises(InvalidMeasurementError, match=r"GenericStereoFactor3D on x1, l1: its error .* not finite"):
        sm.optimize()
    assert sm.values.equals(before, 0.0)  # the estimate did not move


@pytest.mark.parametrize("value", [gtsam.Pose3(np.array([[1, 0, 0, np.nan], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])),
                                   np.array([1.0, np.inf, 0.0])])
def test_non_finite_value_names_key(value):
    sm = small_smoother()
    with pytest.raises(InvalidMeasurementError, match="key l7 is not finite"):
        insert(sm, L(7), value)
    assert not sm.exists(L(7))


# ---------------------------------------------------------------------------- geometry (the simulator's)
@pytest.mark.parametrize("p", [np.array([0.1, 0.0, -4.0]), np.array([0.1, 0.0, 0.0])])
def test_point_behind_camera_or_at_zero_depth(p):
    with pytest.raises(CheiralityError, match="behind the camera"):
        project_mono(np.eye(4), p)
    with pytest.raises(CheiralityError):
        project_stereo(np.eye(4), p, CameraModel(500.0, 500.0, 200.0, 200.0, 0.12, 1.0))


@pytest.mark.parametrize("d", [-3.0, 0.0])
def test_stereo_non_positive_disparity(d):
    z = np.array([220.0, 220.0 - d, 205.0])
    with pytest.raises(InvalidMeasurementError, match="disparity"):
        backproject_stereo(z, CameraModel(500.0, 500.0, 200.0, 200.0, 0.12, 1.0))


# ---------------------------------------------------------------------------- keys
def test_unknown_duplicate_and_marginalized_keys():
    sm = small_smoother()
    with pytest.raises(UnknownKeyError, match=r"factor 0 \(GenericStereoFactor3D\) is on key l42, which has no value"):
        sm.add_factors([gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(210.0, 200.0, 200.0), UNIT, X(0), L(42), CAL)])
    n = sm.num_factors()
    with pytest.raises(UnknownKeyError, match=r"factor 1 .* on key l42"):      # checked before any is added
        sm.add_factors([stereo(sm, X(0), L(0)),
                        gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(210.0, 200.0, 200.0), UNIT, X(0), L(42), CAL)])
    assert sm.num_factors() == n
    with pytest.raises(UnknownKeyError, match="x9"):
        sm.estimate(X(9))
    with pytest.raises(UnknownKeyError, match="key x9 has no value"):
        sm.marginalize([X(9)])
    with pytest.raises(DuplicateKeyError, match="key l0 already has a value"):
        insert(sm, L(0), np.zeros(3))
    sm.add_factors([stereo(sm, p, lm) for p, lm in ((X(0), L(0)), (X(1), L(0)), (X(0), L(1)), (X(1), L(1)))])
    sm.optimize()
    keep_marginalize(sm, [X(0)])
    with pytest.raises(MarginalizedKeyError, match=r"factor 0 \(GenericStereoFactor3D\) is on key x0, which was already marginalized"):
        sm.add_factors([gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(210.0, 200.0, 200.0), UNIT, X(0), L(1), CAL)])
    with pytest.raises(MarginalizedKeyError, match="key x0 was marginalized out of the window and cannot be inserted again"):
        insert(sm, X(0), gtsam.Pose3())
    with pytest.raises(MarginalizedKeyError, match="x0 was marginalized"):
        sm.covariance(X(0))


def test_underconstrained_names_keys():
    sm = small_smoother()
    insert(sm, L(2), np.array([0.1, 0.9, 4.0]))   # three points: x1's rotation about the l0-l1 line is held
    sm.add_factors([stereo(sm, p, lm) for p in (X(0), X(1)) for lm in (L(0), L(1), L(2))])
    sm.covariance(X(1))
    insert(sm, X(5), gtsam.Pose3())  # no factor at all
    with pytest.raises(UnderconstrainedError) as e:
        sm.covariance(X(5))
    assert X(5) in e.value.keys and "x5" in str(e.value)


# ---------------------------------------------------------------------------- triangulation
def test_too_little_parallax_to_triangulate():
    p = np.array([0.3, -0.2, 8.0])
    Ts = [np.eye(4), np.eye(4)]
    Ts[1][:3, 3] = [0.01, 0.0, 0.0]  # 1 cm baseline at 8 m: 0.07 deg
    zs = [project_mono(T, p) for T in Ts]
    with pytest.raises(TriangulationError, match=r"landmark l17: parallax 0\.0\d+ deg over 2 observations is below 1\.5 deg"):
        triangulate(Ts, zs, min_parallax_deg=1.5, key=L(17))
    Ts[1][:3, 3] = [1.0, 0.0, 0.0]
    zs = [project_mono(T, p) for T in Ts]
    np.testing.assert_allclose(triangulate(Ts, zs, min_parallax_deg=1.5, key=L(17)), p, atol=1e-9)
    with pytest.raises(TriangulationError, match=r"landmark l17: triangulated depths .* outside \[0.2, 5\] m"):
        triangulate(Ts, zs, min_parallax_deg=1.5, min_depth_m=0.2, max_depth_m=5.0, key=L(17))
    with pytest.raises(TriangulationError, match="needs two"):
        triangulate(Ts[:1], zs[:1])


# ---------------------------------------------------------------------------- IMU times
@pytest.mark.parametrize("times, words", [
    ([0.1, 0.1025, 0.1025, 0.105], r"not increasing at index 2: (np\.float64\()?0\.1025\)? after (np\.float64\()?0\.1025"),
    ([0.1, 0.1025, 0.1, 0.105], r"not increasing at index 2: (np\.float64\()?0\.1\)? after (np\.float64\()?0\.1025"),
    ([0.1, 0.1025, 0.105, 0.1075, 0.1125, 0.115], r"gap of 0.005 s after t=(np\.float64\()?0\.1075"),
    ([0.0, 0.0025, np.nan], r"IMU time 2 is not finite"),
])
def test_imu_gaps_and_non_increasing_times(times, words):
    with pytest.raises(TimestampError, match=words):
        synthesize_imu(SplineTrajectory.builtin(duration_s=3.0), np.asarray(times))


# ---------------------------------------------------------------------------- data files (cases not in test_io_*)
def _copy_with(src: Path, dst: Path, edits: dict) -> None:
    lines = src.read_text().split("\n")
    for lineno, fn in edits.items():
        lines[lineno - 1] = fn(lines[lineno - 1])
    dst.write_text("\n".join(lines))


def _line_of(path: Path, start: str, nth: int = 0) -> int:
    hits = [i + 1 for i, s in enumerate(path.read_text().split("\n")) if s.startswith(start)]
    return hits[nth]


def test_eqvio_unsorted_times_quaternion_and_header(tmp_path):
    src, dst = Path(eqvio_example_path()), tmp_path / "eq.csv"
    a, b = _line_of(src, "imu,", 10), _line_of(src, "imu,", 11)
    lines = src.read_text().split("\n")
    _copy_with(src, dst, {a: lambda s: lines[b - 1], b: lambda s: lines[a - 1]})  # two IMU rows swapped
    with pytest.raises(DataFormatError, match="non-increasing IMU stamp") as e:
        read_eqvio_csv(dst)
    assert (e.value.line, e.value.field) == (b, "t_abs") and "eq.csv" in str(e.value)
    q = _line_of(src, "meta,,,,,,,,,,,,,,,,,,,,T_ci_qw")
    _copy_with(src, dst, {q: lambda s: s.rsplit(",", 1)[0] + ",0.9"})
    with pytest.raises(DataFormatError, match="quaternion norm") as e:
        read_eqvio_csv(dst)
    assert e.value.line == q and e.value.field.startswith("T_ci_q")
    _copy_with(src, dst, {1: lambda s: s.replace(",gz,", ",gzz,")})
    with pytest.raises(DataFormatError, match="missing column in header") as e:
        read_eqvio_csv(dst)
    assert (e.value.line, e.value.field) == (1, "gz")


def test_kitti_vo_repeated_pose_and_bad_depth(tmp_path):
    cal, poses, factors = map(Path, kitti_vo_example_paths())
    dst = tmp_path / "p.txt"
    lines = poses.read_text().split("\n")
    _copy_with(poses, dst, {3: lambda s: lines[1]})  # line 3 repeats line 2's pose id
    with pytest.raises(DataFormatError, match="repeated") as e:
        read_kitti_vo(cal, dst, factors)
    assert (e.value.line, e.value.field) == (3, "pose_id")
    dst = tmp_path / "f.txt"
    _copy_with(factors, dst, {12: lambda s: " ".join(s.split()[:7] + ["-2.0"])})
    with pytest.raises(DataFormatError, match="non-positive depth") as e:
        read_kitti_vo(cal, poses, dst)
    assert (e.value.line, e.value.field) == (12, "Z")


# ---------------------------------------------------------------------------- options
def test_bad_robust_and_gate_options():
    with pytest.raises(ValueError, match="unknown robust kernel 'tukey'"):
        robust_kernel("tukey", 3)
    with pytest.raises(TypeError, match="robust must be"):
        robust_kernel(1.345, 3)
    from fejgraph.frontend.gating import chi2_threshold
    from fejgraph.robust import Huber

    with pytest.raises(ValueError, match="gate probability"):
        chi2_threshold(3, 1.0)
    with pytest.raises(ValueError, match="Huber threshold"):
        Huber(-1.0)
    from sims.vo_room import VoRoomConfig

    with pytest.raises(ValueError, match="outlier_fraction"):
        VoRoomConfig(outlier_fraction=1.5)


# ---------------------------------------------------------------------------- sweeps
def test_sweep_with_the_real_vo_task_records_a_failing_run_and_goes_on(tmp_path, monkeypatch):
    """A run that raises inside the real VO task is recorded with its typed error and traceback, counted in
    runs_failed, and the other runs finish; the same seeds give the same summary (timings aside)."""
    import json

    import sims.vo_run as vo_run
    from sims.montecarlo import run_seeds, run_sweep
    from sims.vo_experiment import vo_task

    bad_noise_seed = run_seeds(3, 1)[1]
    real_run_vo = vo_run.run_vo

    def run_vo(dataset, backend, *a, **kw):
        if dataset.noise_seed == bad_noise_seed:
            raise UnderconstrainedError("information matrix is singular; the weakest direction involves x4", (X(4),))
        return real_run_vo(dataset, backend, *a, **kw)

    monkeypatch.setattr(vo_run, "run_vo", run_vo)
    params = {"camera": "stereo", "duration_s": 1.0, "variants": ["fej"], "window": 4}

    def sweep(out):
        return run_sweep(vo_task, out, variants=["fej"], n_runs=3, seed=3, params=params, workers=1, progress=False)

    a, b = sweep(tmp_path / "a"), sweep(tmp_path / "b")
    v = a.summary["variants"]["fej"]
    assert (v["runs_ok"], v["runs_failed"]) == (2, 1) and a.failures["fej"] == [1] and a.executed == [0, 1, 2]
    fail = json.loads((tmp_path / "a" / "runs" / "fej" / "run_1.failed.json").read_text())
    assert fail["error"].startswith("UnderconstrainedError: information matrix is singular") and "x4" in fail["error"]
    assert "Traceback" in fail["traceback"] and "run_vo" in fail["traceback"] and fail["scope"] == "variant"
    timing = ("step_ms_median", "step_ms_p95")
    strip = lambda s: {k: x for k, x in s["variants"]["fej"].items() if k not in timing}  # noqa: E731
    assert strip(a.summary) == strip(b.summary) and np.isfinite(v["anees"])
