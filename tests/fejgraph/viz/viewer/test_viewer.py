"""rerun recordings (extra ``viz``): save ``.rrd`` files and read them back with rerun's own API.

rerun-sdk 0.41: ``rerun.chunk.RrdReader(path).stream()`` yields ``Chunk`` objects with
``entity_path`` ("/world/..."), ``num_rows``, ``is_static``, ``timeline_names`` and
``to_record_batch()`` (one column per time line, ``step`` int64 and ``t`` duration[ns], and
one per component, e.g. ``Scalars:scalars``). No viewer is ever spawned here.
"""
from __future__ import annotations

import numpy as np
import pytest
import rerun as rr

from fejgraph.cli.main import main
from fejgraph.metrics import nees, pose_errors
from fejgraph.variants import Variant
from fejgraph.viz.viewer import (RerunLogger, StateClass, load_results_run, log_live,
                                 log_results_dir, open_recording)
from sims.vo_experiment import vo_task
from sims.vo_room import VoRoomConfig, build_vo_room
from fejgraph.backends.vo import SmootherVoBackend
from sims.vo_run import run_vo
from tests.helpers.rerun import column, read_rrd

DURATION_S, WINDOW = 3.0, 5  # 16 stereo frames at 5 Hz; the window of 5 marginalizes from frame 5 on


@pytest.fixture(scope="module")
def dataset():
    return build_vo_room(VoRoomConfig(camera="stereo", duration_s=DURATION_S, window=WINDOW), 11, 12)


@pytest.fixture(scope="module")
def live_recording(dataset, tmp_path_factory):
    path = tmp_path_factory.mktemp("rerun") / "live.rrd"
    log = RerunLogger(open_recording(save=path))
    records = {}
    for v in (Variant.FEJ, Variant.STANDARD):
        records[v.value] = run_vo(dataset, log_live(dataset, SmootherVoBackend(v, dataset.camera_model, False, WINDOW), log))
    log.close()
    return path, records, {v: log.steps_logged(v) for v in records}


def test_live_recording_has_every_entity_and_step(dataset, live_recording):
    path, records, logged = live_recording
    n = dataset.n_frames
    got = read_rrd(path)
    per_step = ["world/truth/trajectory", "world/truth/pose", "metrics/chi2_95/upper"]
    for v in ("fej", "standard"):
        per_step += [f"world/estimate/{v}/{e}" for e in
                     ("trajectory", "pose", "covariance", "window", "marginalized/poses", "landmarks")]
        per_step += [f"metrics/{v}/{m}" for m in ("nees", "nees_rot", "nees_pos", "pos_err_m", "rot_err_deg", "step_ms")]
    per_step += [f"world/estimate/fej/first_estimates/{e}" for e in ("poses", "landmarks", "offsets")]
    for e in per_step:
        assert "/" + e in got, f"{e} missing; recorded: {sorted(got)}"
        assert sorted(got["/" + e]["steps"]) == list(range(n)), e  # exactly one row per step
    np.testing.assert_allclose(sorted(got["/world/estimate/fej/window"]["t_ns"]), dataset.times * 1e9, atol=1)
    assert logged == {"fej": n, "standard": n}
    # STANDARD records no first estimates; the static parts are logged once
    assert not any(e.startswith("/world/estimate/standard/first_estimates") for e in got)
    assert got["/world/truth/landmarks"]["static_rows"] == 1
    assert got["/world"]["static_rows"] >= 2  # view coordinates and the state classes


def test_live_recording_content(dataset, live_recording):
    path, records, _ = live_recording
    got = read_rrd(path)
    # the logged NEES is the run record's NEES of the latest pose
    rec = records["fej"]
    want = nees(pose_errors(rec.T_est, rec.T_true), rec.P)
    logged = np.array([v[0] for v in column(got["/metrics/fej/nees"], "Scalars:scalars")])
    np.testing.assert_allclose(logged, want, rtol=1e-9, atol=1e-12)
    # the window holds at most WINDOW clones; marginalized clones accumulate one per step
    window = column(got["/world/estimate/fej/window"], "Points3D:positions")
    assert max(len(w) for w in window) <= WINDOW + 1 and len(window[-1]) == WINDOW
    marg = column(got["/world/estimate/fej/marginalized/poses"], "Points3D:positions")
    assert [len(m) for m in marg] == [max(0, k + 1 - WINDOW) for k in range(dataset.n_frames)]
    # FEJ landmarks: every state class appears once marginalization has started
    classes = column(got["/world/estimate/fej/landmarks"], "Points3D:class_ids")
    assert set(classes[0]) == {int(StateClass.ACTIVE)}
    assert set(classes[-1]) == {int(c) for c in StateClass}
    std_classes = column(got["/world/estimate/standard/landmarks"], "Points3D:class_ids")
    assert int(StateClass.FIRST_ESTIMATE) not in set(std_classes[-1])


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
    """A results folder in the sweep's layout, made with vo_task (one run, two variants)."""
    from sims.montecarlo import run_sweep

    out = tmp_path_factory.mktemp("results")
    params = {"camera": "stereo", "duration_s": 2.0, "variants": ["fej", "standard"], "window": WINDOW}
    run_sweep(vo_task, out, variants=params["variants"], n_runs=1, seed=5, params=params, workers=1, progress=False)
    return out


def test_replay_results_dir(results_dir, tmp_path):
    path = tmp_path / "replay.rrd"
    res = log_results_dir(results_dir, save=path)
    recs = {v: load_results_run(results_dir / "runs" / v / "run_0.npz") for v in ("fej", "standard")}
    n = len(recs["fej"])
    assert res.steps == {"fej": n, "standard": n} and res.save == path
    got = read_rrd(path)
    for v, r in recs.items():
        for e in ("world/estimate/{v}/trajectory", "world/estimate/{v}/covariance", "metrics/{v}/nees",
                  "metrics/{v}/pos_err_m", "metrics/{v}/rot_err_deg"):
            assert sorted(got["/" + e.format(v=v)]["steps"]) == list(range(n))
        logged = np.array([x[0] for x in column(got[f"/metrics/{v}/nees"], "Scalars:scalars")])
        np.testing.assert_allclose(logged, nees(pose_errors(r.T_est, r.T_true), r.P), rtol=1e-9, atol=1e-12)
        err = np.array([x[0] for x in column(got[f"/metrics/{v}/pos_err_m"], "Scalars:scalars")])
        np.testing.assert_allclose(err, np.linalg.norm(r.T_est[:, :3, 3] - r.T_true[:, :3, 3], axis=1))
        # the ellipsoid sits on the estimate; the window is not in saved runs
        centers = column(got[f"/world/estimate/{v}/covariance"], "Ellipsoids3D:centers")
        np.testing.assert_allclose(np.array([c[0] for c in centers]), r.T_est[:, :3, 3], atol=1e-6)
        assert f"/world/estimate/{v}/window" not in got
    assert sorted(got["/world/truth/trajectory"]["steps"]) == list(range(n))


def test_view_command_saves_and_reports_errors(results_dir, tmp_path, capsys):
    path = tmp_path / "view.rrd"
    assert main(["view", str(results_dir), "--variant", "fej", "--run", "0", "--save", str(path)]) == 0
    got = read_rrd(path)
    assert "/metrics/fej/nees" in got and "/metrics/standard/nees" not in got
    assert f"wrote {path}" in capsys.readouterr().err
    assert main(["view", str(results_dir), "--run", "3", "--save", str(tmp_path / "x.rrd")]) == 2
    assert "no run_3.npz" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "nowhere"), "--save", str(tmp_path / "y.rrd")]) == 2


def test_vo_live_hook_matches_run_0_of_the_sweep(results_dir, tmp_path):
    """'fejgraph vo --rerun --save F' re-runs run 0 live: the same seeds as runs/<v>/run_0.npz."""
    from fejgraph.cli.view import record_live_vo

    path = tmp_path / "vo.rrd"
    settings = {"camera": "stereo", "seed": 5, "duration_s": 2.0, "window": WINDOW, "batch_backend": "lm"}
    steps = record_live_vo(settings, ["fej"], save=path)
    saved = load_results_run(results_dir / "runs" / "fej" / "run_0.npz")
    assert steps == {"fej": len(saved)}
    got = read_rrd(path)
    logged = np.array([x[0] for x in column(got["/metrics/fej/nees"], "Scalars:scalars")])
    np.testing.assert_allclose(logged, nees(pose_errors(saved.T_est, saved.T_true), saved.P), rtol=1e-6, atol=1e-9)
    assert "/world/estimate/fej/first_estimates/poses" in got


def test_vo_command_saves_a_live_recording(tmp_path):
    path, out = tmp_path / "vo.rrd", tmp_path / "out"
    assert main(["vo", "--runs", "1", "--duration", "1.5", "--variants", "fej", "--workers", "1", "--window", "4",
                 "--no-progress", "--out", str(out), "--save", str(path)]) == 0
    saved = load_results_run(out / "runs" / "fej" / "run_0.npz")
    got = read_rrd(path)
    assert sorted(got["/metrics/fej/nees"]["steps"]) == list(range(len(saved)))
    assert sorted(got["/world/estimate/fej/window"]["steps"]) == list(range(len(saved)))
    # the observability monitor: one point per marginalization (every step once the window is full)
    sp = saved.extras["spurious_information"]
    assert len(sp) == len(saved) - 4 > 0
    assert sorted(got["/metrics/fej/spurious_information"]["steps"]) == list(range(4, len(saved)))


def test_vins_command_saves_a_live_recording_of_run_0(tmp_path):
    """'fejgraph vins --save F' re-runs run 0 live: one row per frame, the same NEES as runs/<v>/run_0.npz."""
    path, out = tmp_path / "vins.rrd", tmp_path / "out"
    assert main(["vins", "--duration", "2", "--runs", "1", "--policies", "keep", "--clones", "1", "--fej", "on",
                 "--references", "none", "--no-progress", "--out", str(out), "--save", str(path)]) == 0
    v = "keep-fej-n1-px1"
    saved = load_results_run(out / "runs" / v / "run_0.npz")
    n = len(saved)
    got = read_rrd(path)
    for e in ("world/truth/trajectory", "world/truth/pose", f"world/estimate/{v}/trajectory",
              f"world/estimate/{v}/covariance", f"world/estimate/{v}/window", f"world/estimate/{v}/landmarks",
              f"world/estimate/{v}/marginalized/poses", f"world/estimate/{v}/first_estimates/poses",
              f"metrics/{v}/nees", f"metrics/{v}/pos_err_m", f"metrics/{v}/step_ms"):
        assert sorted(got["/" + e]["steps"]) == list(range(n)), e
    assert got["/world/truth/landmarks"]["static_rows"] == 1
    logged = np.array([x[0] for x in column(got[f"/metrics/{v}/nees"], "Scalars:scalars")])
    np.testing.assert_allclose(logged, nees(pose_errors(saved.T_est, saved.T_true), saved.P), rtol=1e-6, atol=1e-9)
    window = column(got[f"/world/estimate/{v}/window"], "Points3D:positions")
    assert 1 <= max(len(w) for w in window) <= 11  # window 10 clones, plus the new one before marginalizing


def test_euroc_command_saves_aligned_trajectories(tmp_path):
    """'fejgraph euroc --save F' on a 6-s slice: ground truth and the aligned estimate, one step per scored pose."""
    import json
    from pathlib import Path

    from fejgraph import data

    gt = data.path("euroc-v1_01-gt")
    path, out = tmp_path / "euroc.rrd", tmp_path / "out"
    assert main(["euroc", "--gt", str(gt), "--duration", "6", "--variants", "fej", "--policies", "keep",
                 "--no-figures", "--out", str(out), "--save", str(path)]) == 0
    res = json.loads((out / "summary.json").read_text())["results"]["fej/keep"]
    n = res["n_pairs"]
    assert n > 100  # 20 Hz frames over 6 s
    got = read_rrd(path)
    for e in ("world/truth/trajectory", "world/truth/position", "world/estimate/fej/keep/trajectory",
              "world/estimate/fej/keep/position", "metrics/fej/keep/pos_err_m", "metrics/fej/keep/rot_err_deg"):
        assert len(got["/" + e]["steps"]) == n, e
    steps = sorted(got["/world/estimate/fej/keep/position"]["steps"])
    assert steps == sorted(set(steps)) and steps[0] == 0
    err = np.array([x[0] for x in column(got["/metrics/fej/keep/pos_err_m"], "Scalars:scalars")])
    assert np.sqrt(np.mean(err ** 2)) == pytest.approx(res["ate_pos_m"], rel=1e-6)
    assert not any("/nees" in e for e in got)  # no covariances on EuRoC


def test_public_helpers():
    from fejgraph.viz.viewer import hex_to_rgb, require_rerun

    assert hex_to_rgb("#1f77b4") == (31, 119, 180) and hex_to_rgb("ff0000") == (255, 0, 0)
    assert require_rerun() is rr
