"""Monte-Carlo runner: files per run, resume after interrupt, failures, determinism, executors."""
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from fejgraph.errors import DataFormatError
from fejgraph.metrics import RunRecord, chi2_band
from sims.montecarlo import (RunAborted, RunFailure, call_variant, load_failures, load_partials, load_runs,
                             run_seeds, run_sweep, write_summary)
import tests.helpers.montecarlo
from tests.helpers.montecarlo import K_OVER, VARIANTS, toy_task, toy_task_of


def _files(out: Path, variant: str) -> list[str]:
    return sorted(p.name for p in (out / "runs" / variant).iterdir() if not p.name.startswith("."))


def _sweep(out, **kw):
    kw.setdefault("workers", 1)
    return run_sweep(toy_task, out, variants=VARIANTS, n_runs=kw.pop("n_runs", 6), seed=kw.pop("seed", 7),
                     config={"case": "toy"}, progress=False, **kw)


def test_seeds_are_deterministic_distinct_and_independent_of_run_count():
    s = [run_seeds(7, k) for k in range(50)]
    assert s == [run_seeds(7, k) for k in range(50)]
    flat = [x for pair in s for x in pair]
    assert len(set(flat)) == len(flat)
    assert run_seeds(8, 0) != s[0]
    assert all(run_seeds(7, k, fixed_map=True)[0] == s[0][0] for k in range(5))


def test_sweep_writes_runs_failures_and_summary(tmp_path):
    res = _sweep(tmp_path, params={"task_fail_run": 3})
    summ = json.loads((tmp_path / "summary.json").read_text())
    assert summ == res.summary
    assert summ["config"]["case"] == "toy" and summ["config"]["montecarlo"]["seed"] == 7
    assert len(summ["config"]["montecarlo"]["run_seeds"]) == 6
    v = summ["variants"]
    keys = {"anees", "anees_rot", "anees_pos", "rmse_rot_deg", "rmse_pos_m", "step_ms_median", "step_ms_p95",
            "runs_ok", "runs_failed"}
    assert set(v) == set(VARIANTS) and all(set(e) == keys for e in v.values())
    assert (v["consistent"]["runs_ok"], v["consistent"]["runs_failed"]) == (5, 1)     # task failure in run 3
    assert (v["flaky"]["runs_ok"], v["flaky"]["runs_failed"]) == (4, 2)               # + its own in run 1
    assert res.failures["flaky"] == [1, 3] and res.failures["consistent"] == [3]
    lo, hi = chi2_band(6, 5 * 25, 0.999)
    assert lo < v["consistent"]["anees"] < hi
    assert v["overconfident"]["anees"] == pytest.approx(K_OVER * v["consistent"]["anees"], rel=1e-9)
    # files: one per (variant, run), npz arrays and seeds
    assert _files(tmp_path, "flaky") == sorted(["run_0.npz", "run_1.failed.json", "run_2.npz",
                                                "run_3.failed.json", "run_4.npz", "run_5.npz"])
    with np.load(tmp_path / "runs" / "consistent" / "run_2.npz") as z:
        assert {"t", "T_true", "T_est", "P", "step_ms", "map_seed", "noise_seed"} <= set(z.files)
        assert z["T_est"].shape == (25, 4, 4) and z["P"].shape == (25, 6, 6)
        assert (int(z["map_seed"]), int(z["noise_seed"])) == run_seeds(7, 2)
    f1 = json.loads((tmp_path / "runs" / "flaky" / "run_1.failed.json").read_text())
    assert f1["scope"] == "variant" and f1["error"].startswith("ValueError: flaky variant diverged")
    assert "_flaky" in f1["traceback"] and "Traceback" in f1["traceback"]
    f3 = json.loads((tmp_path / "runs" / "consistent" / "run_3.failed.json").read_text())
    assert f3["scope"] == "task" and "RuntimeError: simulator blew up" in f3["traceback"]
    assert [f["run_index"] for f in load_failures(tmp_path)["flaky"]] == [1, 3]
    # loading from disk reproduces the summary; records carry seeds and extras
    runs = load_runs(tmp_path)
    assert [r.run_index for r in runs["consistent"]] == [0, 1, 2, 4, 5]
    assert int(runs["consistent"][1].extras["rejected"]) == 1
    assert write_summary(tmp_path)["variants"] == v


def test_existing_runs_need_resume_or_overwrite(tmp_path):
    _sweep(tmp_path, n_runs=2)
    from sims.montecarlo import ResumeError

    with pytest.raises(ResumeError, match="already holds runs"):
        _sweep(tmp_path, n_runs=2)
    res = _sweep(tmp_path, n_runs=2, overwrite=True)
    assert res.executed == [0, 1]
    with pytest.raises(ValueError, match="seed"):
        _sweep(tmp_path, n_runs=2, seed=8, resume=True)


@pytest.mark.parametrize("workers", [1, 2])
def test_interrupt_then_resume_finds_every_run_exactly_once(tmp_path, workers):
    flag = tmp_path / "interrupt.flag"
    flag.touch()
    out = tmp_path / "out"
    params = {"interrupt_run": 4, "interrupt_flag": str(flag)}
    with pytest.raises(KeyboardInterrupt):
        _sweep(out, n_runs=8, params=params, workers=workers)
    done = {int(n.split("_")[1].split(".")[0]) for n in _files(out, "consistent")}
    assert 4 not in done and ({0, 1, 2, 3} <= done if workers == 1 else len(done) >= 1)
    assert not (out / "summary.json").exists()
    flag.unlink()
    res = _sweep(out, n_runs=8, params=params, workers=workers, resume=True)
    assert sorted(res.skipped) == sorted(done) and sorted(res.executed) == sorted(set(range(8)) - done)
    for v in VARIANTS:
        names = _files(out, v)
        idx = [int(n.split("_")[1].split(".")[0]) for n in names]
        assert sorted(idx) == list(range(8)), (v, names)       # each run exactly once
    ref = _sweep(tmp_path / "ref", n_runs=8, params=params)
    assert res.summary["variants"] == ref.summary["variants"]


@pytest.mark.parametrize("workers", [1, 2])
def test_per_variant_units_equal_whole_runs_and_resume_only_the_missing_pairs(tmp_path, workers):
    flag = tmp_path / "interrupt.flag"
    flag.touch()
    out = tmp_path / "out"
    params = {"interrupt_run": 2, "interrupt_flag": str(flag), "interrupt_variant": "overconfident",
              "task_fail_run": 4}
    with pytest.raises(KeyboardInterrupt):
        _sweep(out, n_runs=5, params=params, workers=workers, per_variant=True)
    done = {v: {int(n.split("_")[1].split(".")[0]) for n in _files(out, v)} for v in VARIANTS}
    assert 2 not in done["overconfident"]
    if workers == 1:  # units run in order (run, variant): run 2's first variant finished before
        assert done["consistent"] == {0, 1, 2} and done["overconfident"] == {0, 1} and done["flaky"] == {0, 1}
    flag.unlink()
    res = _sweep(out, n_runs=5, params=params, workers=workers, per_variant=True, resume=True)
    for v in VARIANTS:
        idx = sorted(int(n.split("_")[1].split(".")[0]) for n in _files(out, v))
        assert idx == list(range(5)), v                       # each pair exactly once
    assert sorted(res.executed) == sorted({k for v in VARIANTS for k in set(range(5)) - done[v]})
    ref = _sweep(tmp_path / "ref", n_runs=5, params=params)   # whole runs, no interrupt
    assert res.summary["variants"] == ref.summary["variants"]
    assert res.summary["config"]["montecarlo"]["unit"] == "variant"
    assert ref.summary["config"]["montecarlo"]["unit"] == "run"
    f = json.loads((out / "runs" / "flaky" / "run_4.failed.json").read_text())
    assert f["scope"] == "task" and "simulator blew up" in f["error"]  # a task failure fails only its unit


def test_same_seeds_identical_summary_other_seed_differs(tmp_path):
    a = _sweep(tmp_path / "a", n_runs=3).summary["variants"]
    b = _sweep(tmp_path / "b", n_runs=3).summary["variants"]
    c = _sweep(tmp_path / "c", n_runs=3, seed=99).summary["variants"]
    assert a == b and a != c


def test_process_pool_equals_inline(tmp_path):
    a = _sweep(tmp_path / "inline", n_runs=4, workers=1)
    b = _sweep(tmp_path / "pool", n_runs=4, workers=2)
    assert a.summary["variants"] == b.summary["variants"]
    assert a.summary["config"]["montecarlo"] == b.summary["config"]["montecarlo"]


def test_any_executor_and_bad_task_output(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as ex:
        a = _sweep(tmp_path / "threads", n_runs=3, executor=ex)
    assert a.summary["variants"] == _sweep(tmp_path / "inline", n_runs=3).summary["variants"]
    res = run_sweep(_bad_task, tmp_path / "bad", variants=["x"], n_runs=2, seed=0, workers=1, progress=False)
    assert res.summary["variants"]["x"]["runs_failed"] == 2 and res.summary["variants"]["x"]["anees"] is None


def _bad_task(run_index, map_seed, noise_seed):
    return {"x": "not a record"}


def test_load_runs_names_malformed_file(tmp_path):
    d = tmp_path / "runs" / "v"
    d.mkdir(parents=True)
    np.savez(d / "run_0.npz", t=np.zeros(2))
    with pytest.raises(DataFormatError, match="run_0.npz"):
        load_runs(tmp_path)


def _aborting(run_index: int, map_seed: int, noise_seed: int) -> dict:
    """"consistent" from :func:`toy_task`, and "aborts" which raises at step 10 of run 1 keeping steps 0-9."""
    rec = toy_task(run_index, map_seed, noise_seed)["consistent"]

    def aborts():
        if run_index == 1:
            part = RunRecord(rec.t[:10], rec.T_true[:10], rec.T_est[:10], rec.P[:10] / K_OVER, rec.step_ms[:10])
            raise RunAborted(10, 25, 1.0, ValueError("lost track"), partial=part)
        return rec

    return {"consistent": rec, "aborts": call_variant(aborts)}


def test_a_failed_run_keeps_its_completed_steps(tmp_path):
    run_sweep(_aborting, tmp_path, variants=["consistent", "aborts"], n_runs=3, seed=7, workers=1, progress=False)
    f1 = json.loads((tmp_path / "runs" / "aborts" / "run_1.failed.json").read_text())
    assert f1["error"].startswith("RunAborted: frame 10 of 25 (t = 1.0 s): ValueError: lost track")
    assert f1["completed_steps"] == 10
    (part,) = load_partials(tmp_path)["aborts"]
    assert len(part) == 10 and part.run_index == 1
    summ = json.loads((tmp_path / "summary.json").read_text())
    assert summ["variants"]["aborts"]["runs_ok"] == 2 and summ["variants"]["aborts"]["runs_failed"] == 1
    uf = summ["details"]["aborts"]["until_failure"]
    assert (uf["runs"], uf["steps"]) == (1, 10)
    # the partial steps were made overconfident by K_OVER: their NEES is K_OVER times the true one's
    ref = load_runs(tmp_path, ["consistent"], [1])["consistent"][0]
    from fejgraph.metrics import nees, pose_errors
    assert uf["anees"] == pytest.approx(K_OVER * nees(pose_errors(ref.T_est[:10], ref.T_true[:10]), ref.P[:10]).mean())
    assert summ["details"]["consistent"]["until_failure"] is None


def test_run_aborted_pickles_and_task_failures_keep_no_partial(tmp_path):
    import pickle

    part = toy_task(0, 1, 2)["consistent"]
    exc = pickle.loads(pickle.dumps(RunAborted(3, 25, 0.3, ValueError("x"), partial=part)))
    assert (exc.frame, exc.frames, str(exc)) == (3, 25, "frame 3 of 25 (t = 0.3 s): ValueError: x")
    np.testing.assert_array_equal(exc.partial.T_est, part.T_est)

    def whole_task_aborts(run_index, map_seed, noise_seed):
        raise RunAborted(3, 25, 0.3, ValueError("x"), partial=part)

    run_sweep(whole_task_aborts, tmp_path, variants=["a", "b"], n_runs=1, seed=0, workers=1, progress=False)
    assert load_partials(tmp_path) == {"a": [], "b": []}
    assert json.loads((tmp_path / "runs" / "a" / "run_0.failed.json").read_text())["completed_steps"] is None


def test_until_failure_leaves_out_nonfinite_steps():
    from sims.montecarlo import until_failure

    rec = toy_task(0, 1, 2)["consistent"]
    P = rec.P.copy()
    P[-1] = 0.0  # a singular covariance on the last step before a failure
    bad = RunRecord(rec.t, rec.T_true, rec.T_est, P, rec.step_ms)
    good = RunRecord(rec.t[:-1], rec.T_true[:-1], rec.T_est[:-1], rec.P[:-1], rec.step_ms[:-1])
    ub, ug = until_failure([bad]), until_failure([good])
    assert ub["nonfinite"] == 1 and ub["steps"] == 25 and ub["anees"] == pytest.approx(ug["anees"])


def test_resume_warns_when_the_code_changed(tmp_path):
    _sweep(tmp_path, n_runs=2)
    sweep = json.loads((tmp_path / "sweep.json").read_text())
    assert len(sweep["config"]["montecarlo"]["code"]["source_sha256"]) == 64
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _sweep(tmp_path, n_runs=2, resume=True)  # same code: silent
    sweep["config"]["montecarlo"]["code"]["source_sha256"] = "0" * 64
    (tmp_path / "sweep.json").write_text(json.dumps(sweep))
    with pytest.warns(UserWarning, match="source code different"):
        _sweep(tmp_path, n_runs=2, resume=True)


def test_resume_that_adds_variants_is_silent_other_params_are_refused(tmp_path):
    from sims.montecarlo import ResumeError

    run_sweep(toy_task_of, tmp_path, variants=["consistent"], n_runs=1, seed=7, workers=1, progress=False,
              params={"variants": ["consistent"], "n_steps": 5})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = run_sweep(toy_task_of, tmp_path, variants=["consistent", "flaky"], n_runs=1, seed=7, workers=1,
                        progress=False, resume=True, params={"variants": ["consistent", "flaky"], "n_steps": 5})
    assert res.summary["variants"]["flaky"]["runs_ok"] == 1
    with pytest.raises(ResumeError, match="n_steps=5 there, 6 now"):
        run_sweep(toy_task_of, tmp_path, variants=["consistent"], n_runs=1, seed=7, workers=1, progress=False,
                  resume=True, params={"variants": ["consistent"], "n_steps": 6})


def test_run_failure_from_exception():
    try:
        raise ZeroDivisionError("boom")
    except ZeroDivisionError as exc:
        f = RunFailure.from_exception(exc)
    assert f.error == "ZeroDivisionError: boom" and "test_run_failure_from_exception" in f.traceback


@pytest.mark.slow
def test_dask_local_cluster_equals_local_pool(tmp_path):
    import cloudpickle
    import distributed

    # Dask workers cannot import the tests' modules: ship the task by value.
    cloudpickle.register_pickle_by_value(tests.helpers.montecarlo)
    try:
        with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                      dashboard_address=None) as cluster:
            d = _sweep(tmp_path / "dask", n_runs=4, scheduler_address=cluster.scheduler_address)
    finally:
        cloudpickle.unregister_pickle_by_value(tests.helpers.montecarlo)
    local = _sweep(tmp_path / "local", n_runs=4, workers=2)
    assert d.executed == [0, 1, 2, 3]
    assert d.summary["variants"] == local.summary["variants"]


def _always_aborts(run_index: int, map_seed: int, noise_seed: int) -> dict:
    rec = toy_task(run_index, map_seed, noise_seed)["consistent"]

    def aborts():
        part = RunRecord(rec.t[:8], rec.T_true[:8], rec.T_est[:8], rec.P[:8], rec.step_ms[:8])
        raise RunAborted(8, 25, 0.8, ValueError("lost track"), partial=part)

    return {"fej": rec, "standard": call_variant(aborts)}


def test_report_draws_a_variant_that_failed_everywhere_until_its_failure(tmp_path, monkeypatch):
    import fejgraph.viz as viz
    from sims.vo_report import write_vo_report

    drawn = {}
    real = viz.figure_consistency
    monkeypatch.setattr(viz, "figure_consistency", lambda path, sums, title=None: drawn.update(sums) or real(path, sums, title))
    run_sweep(_always_aborts, tmp_path, variants=["fej", "standard"], n_runs=2, seed=3, workers=1, progress=False)
    summary = write_vo_report(tmp_path)
    assert summary["variants"]["standard"]["runs_ok"] == 0
    assert set(drawn) == {"fej", "standard (until failure, 2 runs)"}
    assert drawn["standard (until failure, 2 runs)"]["n_steps"] == 8
    assert (tmp_path / "consistency.png").is_file()
    assert "standard: over the 16 steps its 2 failed run(s) completed" in (tmp_path / "summary.md").read_text()


def _aborting_while(flag: str):
    """:func:`_aborting` while the file ``flag`` exists, then every run succeeds (a fixed bug)."""
    def task(run_index: int, map_seed: int, noise_seed: int, only=None) -> dict:
        out = _aborting(run_index, map_seed, noise_seed) if Path(flag).exists() else \
            {"consistent": (r := toy_task(run_index, map_seed, noise_seed)["consistent"]), "aborts": r}
        return out if only is None else {v: out[v] for v in only}
    return task


@pytest.mark.parametrize("per_variant", [False, True])
def test_resume_with_retry_failed_reruns_only_the_failed_runs_and_replaces_their_records(tmp_path, per_variant):
    flag = tmp_path / "bug"
    flag.touch()
    out = tmp_path / "sweep"
    kw = dict(variants=["consistent", "aborts"], n_runs=3, seed=7, workers=1, progress=False, per_variant=per_variant)
    run_sweep(_aborting_while(str(flag)), out, **kw)
    assert _files(out, "aborts") == ["run_0.npz", "run_1.failed.json", "run_1.partial.npz", "run_2.npz"]
    flag.unlink()
    # a plain resume counts the failure as finished; retry_failed runs it again
    assert run_sweep(_aborting_while(str(flag)), out, resume=True, **kw).executed == []
    res = run_sweep(_aborting_while(str(flag)), out, resume=True, retry_failed=True, **kw)
    assert res.executed == [1] and not any(res.failures.values())
    assert _files(out, "aborts") == ["run_0.npz", "run_1.npz", "run_2.npz"]
    summ = json.loads((out / "summary.json").read_text())
    assert summ["variants"]["aborts"]["runs_ok"] == 3 and summ["variants"]["aborts"]["runs_failed"] == 0
