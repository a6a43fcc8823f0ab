"""KITTI 00 stereo VO on real measurements: front-end gates, back ends through the VO interface, summary."""
import json

import numpy as np
import pytest

from fejgraph.io import read_kitti_vo, read_tum
from realdata.kitti_frontend import KittiFrontEndParams, kitti_front_end
from realdata.kitti_run import FLU_FROM_CAMERA, run_kitti, run_kitti_variant, write_kitti_report

SUMMARY_KEYS = ("ate_pos_m", "ate_rot_deg", "alignment", "rpe", "wall_s", "realtime_factor", "gated_fraction",
                "final_dist_m", "elevation_final_m", "nees_mean")


@pytest.fixture(scope="module")
def data():
    return read_kitti_vo(max_pose=8)


@pytest.fixture(scope="module")
def fe(data):
    return kitti_front_end(data)


def test_front_end_gates(data, fe):
    st = fe.stats
    assert st["frames"] == len(data.poses) and st["rows"] == len(data.factors)
    assert st["rejected_disparity"] == int(np.count_nonzero(data.factors.uL - data.factors.uR < 1.0))
    assert st["accepted"] + st["rejected_disparity"] + st["rejected_chi2"] == st["rows"]
    assert 0 < st["gated_fraction"] < 0.05
    # every landmark starts at exactly one accepted row: its first one
    starts = np.concatenate([f.rows[f.new] for f in fe.frames])
    assert len(starts) == len(np.unique(data.factors.landmark_id[starts])) == st["landmarks"]
    # a stricter gate rejects at least as much
    strict = kitti_front_end(data, KittiFrontEndParams(min_disparity_px=3.0, chi2_level=0.9)).stats
    assert strict["rejected_disparity"] >= st["rejected_disparity"] and strict["rejected_chi2"] >= st["rejected_chi2"]
    # the tracked poses stay near the file's (which the back ends never see beyond the first)
    P = np.stack([data.poses[f.pose_id][:3, 3] for f in fe.frames])
    assert np.linalg.norm(fe.T_track[:, :3, 3] - P, axis=1).max() < 0.05
    assert np.isclose(np.linalg.det(FLU_FROM_CAMERA), 1.0)


def test_fej_equals_batch_inside_the_window(data, fe):
    """Shorter than the window nothing is marginalized, so FEJ is BATCH step for step."""
    r_fej = run_kitti_variant(fe, data, "fej", window=40)
    r_bat = run_kitti_variant(fe, data, "batch", window=40)
    assert r_fej.error is None and r_bat.error is None and len(r_fej.t) == len(fe.frames)
    np.testing.assert_allclose(r_fej.T_est, r_bat.T_est, atol=1e-9)
    np.testing.assert_allclose(r_fej.P, r_bat.P, rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(r_fej.T_lagged, r_bat.T_final, atol=1e-9)
    # the guesses come from the back end's own estimates; the frame-0 gauge prior holds it at the file's pose
    np.testing.assert_allclose(r_fej.T_est[0], data.poses[fe.frames[0].pose_id], atol=1e-6)


def test_retired_keep_matches_the_dense_prior(data, fe):
    """Window 3 over 9 frames, KEEP by retired poses (fejgraph.engine.marginalize.keep_retire): KEEP's
    information without a prior on the landmarks; the estimates and covariances of KEEP's elimination
    to round-off."""
    from fejgraph.engine.marginalize import retired_keys
    from realdata.kitti_run import kitti_backend

    made = []
    own = lambda *a: made.append(kitti_backend(*a)) or made[-1]  # noqa: E731
    r_re = run_kitti_variant(fe, data, "fej", window=3, make_backend=own)
    r_de = run_kitti_variant(fe, data, "fej", window=3, sparse_keep=False, make_backend=own)
    assert r_re.error is None and r_de.error is None
    re_, de = made[0].smoother, made[1].smoother
    assert retired_keys(re_) and not retired_keys(de)
    points = lambda c, i: [k for k in c.slot_keys[i] if c.dims[k] == 3]  # noqa: E731
    assert not any(points(re_, i) for i in re_.prior_slots)
    assert any(len(points(de, i)) > 1 for i in de.prior_slots)
    np.testing.assert_allclose(r_re.T_est, r_de.T_est, atol=1e-7)
    np.testing.assert_allclose(r_re.P, r_de.P, rtol=1e-5, atol=1e-12)


def test_summary_files(data, tmp_path):
    s = run_kitti(data, ["fej", "standard", "batch"], tmp_path, window=40)
    disk = json.loads((tmp_path / "summary.json").read_text())
    assert set(disk["results"]) == {"fej", "standard", "batch"}
    for v, r in disk["results"].items():
        for k in SUMMARY_KEYS:
            assert k in r, (v, k)
        assert r["alignment"] == "none" and r["failed"] is None and r["steps"] == len(data.poses)
        assert r["ate_pos_m"] < 0.01 and r["realtime_factor"] > 0
    assert disk["results"]["fej"]["ate_pos_m"] == pytest.approx(disk["results"]["batch"]["ate_pos_m"], abs=1e-8)
    assert s["reference"]["variance_factor"] > 0 and s["config"]["window"] == 40
    for f in ("trajectories.png", "errors.png", "nees.png", "trajectories/reference.tum", "trajectories/fej.tum"):
        assert (tmp_path / f).is_file(), f
    assert len(read_tum(tmp_path / "trajectories" / "fej.tum")) == len(data.poses)
    # the report is rebuilt from runs/*.npz without rerunning
    again = write_kitti_report(tmp_path, figures=False)
    for v in ("fej", "standard", "batch"):
        for k in ("ate_pos_m", "final_dist_m", "nees_mean", "wall_s"):
            assert again["results"][v][k] == pytest.approx(disk["results"][v][k], rel=1e-12)


def test_cli_kitti(tmp_path):
    from fejgraph.cli.main import main

    assert main(["kitti", "--variants", "fej,nope", "--out", str(tmp_path)]) == 2
    rc = main(["kitti", "--variants", "lock-batch", "--max-pose", "3", "--no-figures", "--out", str(tmp_path)])
    assert rc == 0
    r = json.loads((tmp_path / "summary.json").read_text())["results"]["lock-batch"]
    assert r["failed"] is None and r["ate_pos_m"] < 0.01
