"""The VINS driver (sims.vins_run), the study and its CLI (sims.vins_experiment, fejgraph vins): short seeded
runs on the built-in trajectory."""
from __future__ import annotations

import json

import numpy as np
import pytest

from fejgraph.backends.gtsam_vins import LockBatchVinsBackend
from fejgraph.backends.vins import SmootherVinsBackend, VinsCamera, WindowSchedule
from fejgraph.cli.main import main as cli_main
from sims.vins_run import run_vins
from tests.helpers.vins import short_vins_run


@pytest.fixture
def short_ds():
    return short_vins_run()


def test_cli_writes_summary_tables_and_figure(tmp_path):
    out = tmp_path / "vins"
    code = cli_main(["vins", "--duration", "1.5", "--policies", "cklam", "--fej", "on,off", "--clones", "2",
                     "--references", "lock-incremental,batch", "--window", "4", "--runs", "1", "--out", str(out)])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    rows = summary["rows"]
    keys = {"policy", "fej", "clones", "noise_px", "ate_rot_deg", "ate_pos_m", "anees_rot", "anees_pos",
            "ate_rot_deg_posyaw", "ate_pos_m_posyaw", "step_ms_mean", "step_ms_std", "runs_ok", "runs_failed"}
    assert all(keys <= set(r) for r in rows)
    # aligning position and yaw can only lower the position error (the identity is one candidate)
    assert all(0.0 <= r["ate_pos_m_posyaw"] <= r["ate_pos_m"] + 1e-12 for r in rows)
    assert {(r["policy"], r["fej"], r["clones"]) for r in rows} == {("cklam", True, 2), ("cklam", False, 2),
                                                                    ("lock-incremental", False, 2), ("batch", False, 0)}
    assert all(r["runs_ok"] == 1 and r["runs_failed"] == 0 for r in rows)
    assert summary["config"]["policies"] == ["cklam"] and summary["config"]["clones"] == [2]
    for name in ("table1.md", "table1.csv", "table1.tex", "fig7_px1.png"):
        assert (out / name).stat().st_size > 0
    z = np.load(out / "runs" / "cklam-fej-n2-px1" / "run_0.npz")
    assert z["T_est"].shape[1:] == (4, 4) and z["P"].shape[1:] == (6, 6) and len(z["t"]) == len(z["step_ms"])
    # 'fejgraph report DIR' regenerates the same summary, tables and figure from the saved runs
    written = {name: (out / name).read_bytes() for name in ("table1.md", "table1.csv", "table1.tex", "fig7_px1.png")}
    for name in ("summary.json", *written):
        (out / name).unlink()
    assert cli_main(["report", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["rows"] == rows
    for name, data in written.items():  # byte for byte
        assert (out / name).read_bytes() == data, name


def test_vins_task_only_one_variant_equals_it_in_the_whole_run():
    from dataclasses import asdict

    from sims.vins_experiment import VinsStudyConfig, variant_specs, vins_task

    cfg = VinsStudyConfig(trajectory="builtin", policies=("keep", "marg"), fej=(True,), clones=(2,),
                          noise_px=(1.0, 3.0), duration_s=1.5, window=4, references=(), builtin_duration_s=4.0)
    names = [s.name for s in variant_specs(cfg)]
    whole = vins_task(0, 5, 6, study=asdict(cfg))
    pick = names[-1]  # a 3 px variant: its dataset is built without the 1 px one before it
    alone = vins_task(0, 5, 6, study=asdict(cfg), only=(pick,))
    assert set(whole) == set(names) and set(alone) == {pick}
    for name in ("T_est", "P", "T_true"):
        assert np.array_equal(getattr(alone[pick], name), getattr(whole[pick], name)), name


def test_cli_runs_the_references_alone(tmp_path):
    out = tmp_path / "refs"
    assert cli_main(["vins", "--duration", "1.5", "--policies", "none", "--references", "lock-batch",
                     "--clones", "2", "--window", "4", "--runs", "1", "--out", str(out)]) == 0
    rows = json.loads((out / "summary.json").read_text())["rows"]
    assert [(r["policy"], r["runs_ok"]) for r in rows] == [("lock-batch", 1)]


def test_cli_with_nothing_to_run_names_the_cause(tmp_path, capsys):
    assert cli_main(["vins", "--policies", "none", "--references", "none", "--out", str(tmp_path / "x")]) == 2
    assert "nothing to run" in capsys.readouterr().err


def test_retry_failed_needs_resume(tmp_path, capsys):
    assert cli_main(["vins", "--retry-failed", "--out", str(tmp_path / "x")]) == 2
    assert "pass --resume" in capsys.readouterr().err


def test_a_failing_vins_back_end_keeps_the_steps_before_it(short_ds, breaking_at):
    from sims.montecarlo import RunAborted

    cam, sched = VinsCamera.from_dataset(short_ds), WindowSchedule(4, 1)
    Breaks = breaking_at(SmootherVinsBackend, 12)
    with pytest.raises(RunAborted, match=r"frame 12 of \d+ \(t = 1.2 s\): UnderconstrainedError: synthetic") as e:
        run_vins(short_ds, Breaks("fej", "keep", cam, sched))
    part, whole = e.value.partial, run_vins(short_ds, SmootherVinsBackend("fej", "keep", cam, sched))
    assert len(part) == 12 and e.value.frame == 12
    np.testing.assert_array_equal(part.T_est, whole.T_est[:12])
    np.testing.assert_array_equal(part.P, whole.P[:12])
    assert int(part.extras["landmarks"]) <= int(whole.extras["landmarks"])


def test_lm_lambda_initial_reaches_our_smoothers_and_only_a_set_value_enters_the_sweep_params(short_ds):
    from fejgraph.backends.lm import study_lm_settings
    from sims.vins_experiment import ExperimentError, VinsStudyConfig, make_backend, sweep_params, variant_specs

    default = VinsStudyConfig(policies=("drop",), fej=(True,), clones=(1,), references=("lock-batch",))
    tuned = VinsStudyConfig(policies=("drop",), fej=(True,), clones=(1,), references=("lock-batch",),
                            lm_lambda_initial=1e-12)
    smoother_spec, lock_spec = variant_specs(tuned)
    assert make_backend(smoother_spec, short_ds, 4, tuned.lm_lambda_initial).lm.lambda_initial == 1e-12
    assert (make_backend(smoother_spec, short_ds, 4, default.lm_lambda_initial).lm.lambda_initial
            == study_lm_settings().lambda_initial == 1e-5)
    assert isinstance(make_backend(lock_spec, short_ds, 4, 1e-12), LockBatchVinsBackend)  # GTSAM's own LM
    # sweeps begun before the option existed resume without a params warning; a set value is compared
    assert "lm_lambda_initial" not in sweep_params(default)
    assert sweep_params(tuned)["lm_lambda_initial"] == 1e-12
    for bad in (0.0, -1e-5, float("inf"), float("nan")):
        with pytest.raises(ExperimentError, match="lm_lambda_initial"):
            VinsStudyConfig(lm_lambda_initial=bad)


def test_ended_tracks_reach_the_back_end_and_only_a_changed_value_enters_the_sweep_params(short_ds):
    """DROP with ``ended_tracks="marginalize"`` marginalizes landmarks on a short run (with "remain" none
    with one clone); the setting reaches the back end, bad values are refused."""
    from sims.vins_experiment import (ExperimentError, VinsStudyConfig, _config_from_dict, make_backend, sweep_params,
                                      variant_specs)
    cam = VinsCamera.from_dataset(short_ds)
    recs = {e: run_vins(short_ds, SmootherVinsBackend("fej", "drop", cam, WindowSchedule(4, 1), ended_tracks=e))
            for e in ("remain", "marginalize")}
    assert recs["remain"].extras["backend_landmarks_marginalized"] == 0
    assert recs["marginalize"].extras["backend_landmarks_marginalized"] > 0
    cfg = VinsStudyConfig(policies=("drop",), fej=(True,), clones=(1,), references=(), ended_tracks="marginalize")
    (spec,) = variant_specs(cfg)
    be = make_backend(spec, short_ds, 4, None, cfg.ended_tracks)
    assert be.ended_tracks == "marginalize" and isinstance(be, SmootherVinsBackend)
    # a sweep made before the setting existed ("remain", params without it) resumes as it was made
    assert VinsStudyConfig().ended_tracks == "marginalize" and sweep_params(cfg)["ended_tracks"] == "marginalize"
    assert "ended_tracks" not in sweep_params(VinsStudyConfig(ended_tracks="remain"))
    for rule in ("remain", "marginalize"):  # what a worker rebuilds from the sweep params
        assert _config_from_dict(sweep_params(VinsStudyConfig(ended_tracks=rule))).ended_tracks == rule
    with pytest.raises(ExperimentError, match="ended_tracks"):
        VinsStudyConfig(ended_tracks="forget")
    with pytest.raises(ValueError, match="ended_tracks"):
        SmootherVinsBackend("fej", "drop", cam, ended_tracks="forget")
