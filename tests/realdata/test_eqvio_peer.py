"""The eqvio peer (GTSAM's EqVIOFilter replayed as its C++ example does) and the EuRoC evaluation plumbing."""
import copy
import json

import gtsam_unstable
import numpy as np
import pytest

from fejgraph import data
from fejgraph.backends.eqvio import (buffered_imu_propagation, eqvio_initial_covariance, eqvio_measurement_variance,
                                 eqvio_params, run_eqvio)
from fejgraph.io import read_eqvio_csv, read_tum
from realdata import euroc_run
from realdata.report import positions_trajectory
from fejgraph.trajectory_metrics import Alignment, ate

EUROC_GT = data.path("euroc-v1_01-gt")


@pytest.fixture(scope="module")
def gt():
    return read_tum(EUROC_GT)


@pytest.fixture(scope="module")
def data5():
    return read_eqvio_csv(max_duration=5.0)


def test_params_follow_the_example():
    meta = {"eqf.initial_point_depth": 4.0, "eqf.outlier_threshold_abs": 5.0, "eqf.outlier_threshold_abs_norm": 0.01,
            "eqf.process_var_point": float("nan"), "eqf.input_var_acc": 2e-4, "eqf.feature_retention": "oops",
            "eqf.initial_var_position": 0.5, "eqf.measurement_noise_variance_norm": 3e-5}
    p = eqvio_params(meta)
    default = gtsam_unstable.eqvio.EqVIOFilterParams()
    assert p.initialPointDepth == 4.0
    assert p.outlierThresholdAbs == 0.01  # the later key wins, as in the example's loop
    assert p.pointProcessVariance == default.pointProcessVariance  # not finite: fallback
    assert p.featureRetention == default.featureRetention  # not numeric: fallback
    Q = np.asarray(p.inputNoise)
    np.testing.assert_allclose(np.diag(Q), [1.0] * 3 + [2e-4] * 3 + [1.0] * 6)  # missing: identity block
    assert np.count_nonzero(Q - np.diag(np.diag(Q))) == 0
    S = eqvio_initial_covariance(meta)
    np.testing.assert_allclose(np.diag(S), [0.1] * 6 + [1e-4] * 3 + [0.5] * 3 + [1e-2] * 3 + [1e-5] * 3 + [1e-4] * 3)
    assert eqvio_measurement_variance(meta) == 3e-5 and eqvio_measurement_variance({}) == 1e-4


def test_buffered_propagation_holds_and_trims():
    s = np.array([0.0, 0.005, 0.010, 0.015])
    idx, dt, trim = buffered_imu_propagation(s, 0.0, 0.012)
    np.testing.assert_array_equal(idx, [0, 1, 2])
    np.testing.assert_allclose(dt, [0.005, 0.005, 0.002])
    assert trim == 2  # keep the sample held across the frame
    idx, dt, trim = buffered_imu_propagation(s, 0.012, 0.02)  # last sample held past its successor-less end
    np.testing.assert_array_equal(idx, [2, 3])
    np.testing.assert_allclose(dt, [0.003, 0.005])
    assert trim == 3
    assert buffered_imu_propagation(s, 0.02, 0.02)[0].size == 0


def test_eqvio_first_seconds(data5, gt):
    r = run_eqvio(data5)
    assert r.n_frames == len(data5.frames) and r.n_updates == r.n_frames - 1  # the first frame precedes the IMU
    assert np.all(np.isfinite(r.positions)) and np.all(np.isfinite(r.velocities))
    assert np.all(np.diff(r.t) > 0) and r.landmarks[-1] > 0
    est = positions_trajectory(r.t, r.positions)
    a_py, a_se3 = ate(est, gt, Alignment.POS_YAW), ate(est, gt, Alignment.SE3)
    assert len(a_py.pairs) == r.n_updates
    assert a_py.pos_rmse_m < 0.05 and a_se3.pos_rmse_m <= a_py.pos_rmse_m + 1e-12  # measured: 0.012 m both


def test_euroc_summary_and_evo_agreement(data5, gt, tmp_path):
    s = euroc_run.run_euroc(data5, gt, ["eqvio"], ["keep", "drop"], tmp_path)
    disk = json.loads((tmp_path / "summary.json").read_text())
    assert set(disk["results"]) == {"eqvio"}  # no policy: runs once
    e = disk["results"]["eqvio"]
    for k in ("ate_pos_m", "ate_rot_deg", "alignment", "rpe", "wall_s", "realtime_factor", "gated_fraction"):
        assert k in e
    assert e["alignment"] == "pos_yaw" and e["ate_rot_deg"] is None and e["orientation"] is False
    assert e["ate_pos_m"] == pytest.approx(s["results"]["eqvio"]["ate_pos_m"]) and e["ate_pos_m"] < 0.05
    assert e["wall_s"] > 0 and e["realtime_factor"] == pytest.approx(e["duration_s"] / e["wall_s"])
    for f in ("trajectories.png", "errors.png", "trajectories/eqvio.tum"):
        assert (tmp_path / f).is_file()
    # the written TUM file scored by evo's APE (SE(3) alignment) gives the summary's SE(3) ATE
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(EUROC_GT))
    est = file_interface.read_tum_trajectory_file(str(tmp_path / "trajectories" / "eqvio.tum"))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
    est = copy.deepcopy(est)
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    assert e["ate"]["se3"]["pos_m"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)


def test_unknown_or_unregistered_variant_is_refused(data5, gt, tmp_path):
    assert euroc_run.PLANNED_VARIANTS == ()  # every variant has a back end now
    assert "fixed" in euroc_run.euroc_variant_names()
    with pytest.raises(euroc_run.VariantNotAvailable, match="not available"):
        euroc_run.run_euroc(data5, gt, ["eqvio", "no-such-variant"], ["keep"], tmp_path)
    assert not (tmp_path / "summary.json").exists()  # refused before running anything
    with pytest.raises(euroc_run.VariantNotAvailable, match="unknown variant 'no-such-variant'"):
        euroc_run.parse_names("eqvio,no-such-variant", euroc_run.euroc_variant_names(), "variant")
    from fejgraph.cli.main import main

    rc = main(["euroc", "--gt", str(EUROC_GT), "--variants", "no-such-variant", "--out", str(tmp_path / "cli")])
    assert rc == 2
    assert not (tmp_path / "cli").exists()


def test_registry_plugs_in_a_variant(data5, gt, tmp_path):
    calls = []

    def fake(dataset, policy, options):
        calls.append(policy)
        i = np.searchsorted(gt.stamps, dataset.frames[-1].t)
        tr = gt.slice(0, i)
        return euroc_run.VariantOutput(tr, wall_s=1.0, gated_fraction=0.01)

    euroc_run.register_euroc_variant("test-fake", fake)
    try:
        with pytest.raises(ValueError):
            euroc_run.register_euroc_variant("test-fake", fake)
        s = euroc_run.run_euroc(data5, gt, ["test-fake"], ["keep", "marg"], None)
        assert calls == ["keep", "marg"] and set(s["results"]) == {"test-fake/keep", "test-fake/marg"}
        r = s["results"]["test-fake/marg"]
        assert r["ate_pos_m"] < 1e-9 and r["ate_rot_deg"] < 1e-6 and r["gated_fraction"] == 0.01
        assert r["rpe"]["5m"] is None  # the first 5 s cover less than 5 m of path: no segment
    finally:
        euroc_run._REGISTRY.pop("test-fake", None)
