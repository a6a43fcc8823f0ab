"""The VINS driver (sims.vins_run), the LOCK back ends' window (sims.vins_backends_gtsam), the study
and its CLI (sims.vins_experiment, fejgraph vins): short seeded runs on the built-in trajectory."""
from __future__ import annotations

import json

import numpy as np
import pytest

from fejgraph.cli.main import main as cli_main
from fejgraph.metrics import summarize_runs
from sims.trajectory import SplineTrajectory
from sims.vins import VinsSimConfig, build_vins_sim
from sims.vins_backends_gtsam import LockBatchVinsBackend, LockIncrementalVinsBackend
from sims.vins_experiment import limit_blas_threads
from sims.vins_run import ImuKeys, SmootherVinsBackend, VinsCamera, WindowSchedule, run_vins

limit_blas_threads(1)


@pytest.fixture(scope="module")
def short_ds():
    traj = SplineTrajectory.builtin(duration_s=4.0)
    return build_vins_sim(traj, VinsSimConfig(duration_s=3.0, min_features=30), map_seed=5, noise_seed=6)


def resting_trajectory(move_s: float = 2.0, brake_s: float = 1.5, rest_s: float = 2.5) -> SplineTrajectory:
    """The built-in path, braked linearly to a stop, then at rest (like the end of the Gore file)."""
    base = SplineTrajectory.builtin(duration_s=move_s + brake_s + 1.0)
    t = np.arange(0.0, move_s + brake_s + rest_s, 0.02)
    u = np.clip(t - move_s, 0.0, brake_s)
    s = np.minimum(t, move_s) + u - u**2 / (2 * brake_s)
    R, p = base.pose(np.maximum(s, base.start))
    return SplineTrajectory.from_poses(t, R, p)


class Recorder:
    """Wraps a back end and records, after each step, which of the clones so far are active."""

    def __init__(self, backend):
        self.b, self.active, self.k = backend, [], -1

    def step(self, k, *a):
        ms = self.b.step(k, *a)
        self.active.append(tuple(i for i in range(k + 1) if self.b.is_active(ImuKeys.at(i).pose)))
        return ms

    def __getattr__(self, name):
        return getattr(self.b, name)


@pytest.mark.parametrize("n", [1, 3])
def test_lock_window_matches_the_shifting_window(short_ds, n):
    sched = WindowSchedule(4, n)
    cam = VinsCamera.from_dataset(short_ds)
    ours = Recorder(SmootherVinsBackend("fej", "keep", cam, sched))
    run_vins(short_ds, ours)
    for lock in (LockBatchVinsBackend(cam, sched), LockIncrementalVinsBackend(cam, sched)):
        rec = Recorder(lock)
        run_vins(short_ds, rec)
        assert rec.active == ours.active
    sizes = [len(a) for a in ours.active]
    assert max(sizes) == 4 + n - 1 and sizes[-1] >= 4  # window + N clones optimized, N marginalized at once


def test_cklam_with_one_clone_runs_exactly_as_drop(short_ds):
    cam = VinsCamera.from_dataset(short_ds)
    recs = [run_vins(short_ds, SmootherVinsBackend("fej", p, cam, WindowSchedule(4, 1))) for p in ("drop", "cklam")]
    np.testing.assert_array_equal(recs[0].T_est, recs[1].T_est)
    np.testing.assert_array_equal(recs[0].P, recs[1].P)
    assert recs[1].extras["backend_duplicates"] == 0


@pytest.mark.parametrize("policy", ["keep", "drop", "marg", "cklam"])
def test_every_policy_completes_a_run_that_comes_to_rest(policy):
    """The platform brakes and rests: no parallax for new features, degenerate landmarks are dropped."""
    traj = resting_trajectory()
    ds = build_vins_sim(traj, VinsSimConfig(min_features=30), map_seed=8, noise_seed=9)
    speed = np.linalg.norm(ds.v_world, axis=1)
    assert speed[-15:].max() < 1e-6 and speed[:10].min() > 1.0  # the last 1.5 s: every clone of the window at rest
    rec = run_vins(ds, SmootherVinsBackend("fej", policy, VinsCamera.from_dataset(ds), WindowSchedule(4, 3)))
    assert len(rec) == ds.num_frames and np.all(np.isfinite(rec.P)) and np.all(np.isfinite(rec.T_est))
    s = summarize_runs([rec])
    assert s["rmse_pos_m"] < 0.5 and s["rmse_rot_deg"] < 3.0


@pytest.mark.slow
def test_keep_without_fej_is_far_less_consistent():
    """Chen et al. Table 1: KEEP's ANEES explodes without FEJ; with FEJ it stays near 3."""
    traj = SplineTrajectory.builtin(duration_s=21.0)
    ds = build_vins_sim(traj, VinsSimConfig(duration_s=20.0), map_seed=1, noise_seed=2)
    cam = VinsCamera.from_dataset(ds)
    s = {fej: summarize_runs([run_vins(ds, SmootherVinsBackend("fej" if fej else "standard", "keep", cam, WindowSchedule(10, 1)))])
         for fej in (True, False)}
    assert s[True]["anees_rot"] < 6 and s[True]["anees_pos"] < 6
    assert s[False]["anees_rot"] > 5 * s[True]["anees_rot"]
    assert s[False]["rmse_rot_deg"] > 1.5 * s[True]["rmse_rot_deg"]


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


@pytest.mark.slow
def test_marg_fej_at_3px_does_not_diverge_with_the_study_damping():
    """Gore at 3 px, MARG with FEJ and one clone, run 1 of seed 0, 12 s: with the studies' Marquardt damping
    (fejgraph.backends.lm.study_lm_settings) the estimate stays near the truth; with GTSAM's ``lambda I`` it leaves it
    from frame 47 (ATE 1.6 m on this run, NEES in the hundreds), the failure the damping was chosen against."""
    from dataclasses import replace

    from fejgraph import data
    from fejgraph.backends.lm import study_lm_settings
    from sims.montecarlo import run_seeds

    traj = SplineTrajectory.from_tum(data.resolve("gore"))
    m, n = run_seeds(0, 1)
    ds = build_vins_sim(traj, VinsSimConfig(noise_px=3.0, duration_s=12.0), map_seed=m, noise_seed=n)
    cam = VinsCamera.from_dataset(ds)
    ate = {}
    for name, lm in (("study", study_lm_settings()), ("lambda I", replace(study_lm_settings(), diagonal_damping=False))):
        rec = run_vins(ds, SmootherVinsBackend("fej", "marg", cam, WindowSchedule(10, 1), lm))
        ate[name] = float(np.sqrt(np.mean(np.sum((rec.T_est[:, :3, 3] - rec.T_true[:, :3, 3]) ** 2, axis=1))))
    assert ate["study"] < 0.3 < 1.0 < ate["lambda I"], ate


def test_one_vins_factory_maps_every_variant_to_its_back_end(short_ds):
    """``make_vins_backend`` (the study's and the EuRoC kit's factory): each variant its class; our
    smoother's ended-tracks default is the back end's; an unknown name is refused by name."""
    from fejgraph.variants import Variant
    from sims.vins_backends_gtsam import Isam2BatchVinsBackend
    from sims.vins_experiment import make_vins_backend
    from sims.vins_run import DEFAULT_ENDED_TRACKS

    cam, sched = VinsCamera.from_dataset(short_ds), WindowSchedule(4, 1)
    for name in ("fej", "standard", "fixed"):
        be = make_vins_backend(name, "keep", cam, sched)
        assert isinstance(be, SmootherVinsBackend) and be.variant is Variant.parse(name)
        assert be.ended_tracks == DEFAULT_ENDED_TRACKS and be.policy.value == "keep"
    assert make_vins_backend(Variant.FEJ, "drop", cam, sched, ended_tracks="remain").ended_tracks == "remain"
    assert type(make_vins_backend("lock-batch", "keep", cam, sched)) is LockBatchVinsBackend
    assert type(make_vins_backend("lock-incremental", "keep", cam, sched)) is LockIncrementalVinsBackend
    assert type(make_vins_backend("batch", "keep", cam, sched)) is Isam2BatchVinsBackend
    with pytest.raises(ValueError, match="'cklam-batch'"):
        make_vins_backend("cklam-batch", "keep", cam, sched)
