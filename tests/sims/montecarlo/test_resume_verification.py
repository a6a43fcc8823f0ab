"""Resume verifies that the folder holds a sweep of the same study and settings, and refuses
otherwise (exit 2, naming what differs) without touching a file."""
import json
from pathlib import Path

import pytest

from fejgraph.cli.main import main
from sims.montecarlo import ResumeError, run_sweep

from tests.helpers.montecarlo import toy_task_of

NO_PROGRESS = ["--workers", "1", "--no-progress"]


def _snapshot(d: Path) -> dict:
    return {p.relative_to(d).as_posix(): (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(d.rglob("*"))
            if p.is_file()}


def _refused(argv, capsys, *needles) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)
    return err


def test_vo_resume_of_a_vins_folder_is_refused_and_changes_nothing(tiny_results, capsys):
    d = tiny_results["vins"]
    before = _snapshot(d)
    _refused(["vo", "--resume", str(d), *NO_PROGRESS], capsys, "vins-marginalization", "vo-room")
    assert _snapshot(d) == before


def test_vins_resume_of_a_vo_folder_is_refused_and_changes_nothing(tiny_results, capsys):
    d = tiny_results["vo"]
    before = _snapshot(d)
    _refused(["vins", "--resume", "--out", str(d), "--no-progress"], capsys, "vo-room", "vins-marginalization")
    assert _snapshot(d) == before


@pytest.mark.parametrize("cmd", [["vo", "--resume", "{d}"], ["vins", "--resume", "--out", "{d}"]])
def test_resume_of_a_missing_folder_is_refused(cmd, tmp_path, capsys):
    d = tmp_path / "never-made"
    _refused([c.format(d=d) for c in cmd] + ["--no-progress"], capsys, str(d))
    assert not d.exists()


@pytest.mark.parametrize("study", ["vo", "vins"])
def test_resume_without_sweep_json_is_refused(study, tiny_results, capsys):
    d = tiny_results[study]
    (d / "sweep.json").unlink()
    before = _snapshot(d)
    argv = ["vo", "--resume", str(d)] if study == "vo" else ["vins", "--resume", "--out", str(d)]
    _refused(argv + ["--no-progress"], capsys, "sweep.json")
    assert _snapshot(d) == before


@pytest.mark.parametrize("study, option, needle", [
    ("vo", ["--duration", "2"], "--duration"),
    ("vo", ["--camera", "mono"], "--camera"),
    ("vo", ["--seed", "4"], "--seed"),
    ("vo", ["--wall-offset", "1"], "--wall-offset"),
    ("vins", ["--duration", "2"], "--duration"),
    ("vins", ["--window", "5"], "--window"),
    ("vins", ["--trajectory", "other.txt"], "--trajectory"),
    ("vins", ["--seed", "1"], "--seed"),
])
def test_resume_with_other_settings_is_refused_naming_them(study, option, needle, tiny_results, capsys):
    d = tiny_results[study]
    before = _snapshot(d)
    argv = ["vo", "--resume", str(d)] if study == "vo" else ["vins", "--resume", "--out", str(d)]
    _refused(argv + option + ["--no-progress"], capsys, needle, "sweep.json")
    assert _snapshot(d) == before


def test_vins_resume_takes_its_settings_from_sweep_json(tiny_results, capsys):
    d = tiny_results["vins"]
    runs = {p: p.stat().st_mtime_ns for p in (d / "runs").rglob("run_*.npz")}
    assert main(["vins", "--resume", "--out", str(d), "--no-progress"]) == 0
    assert {p: p.stat().st_mtime_ns for p in (d / "runs").rglob("run_*.npz")} == runs  # nothing run again
    (row,) = json.loads((d / "summary.json").read_text())["rows"]
    assert (row["policy"], row["clones"], row["runs_ok"]) == ("keep", 1, 2)
    capsys.readouterr()
    # a resume may add variants (each depends on the seeds alone) and runs
    assert main(["vins", "--resume", "--out", str(d), "--clones", "1,2", "--runs", "3", "--no-progress"]) == 0
    rows = json.loads((d / "summary.json").read_text())["rows"]
    assert [(r["clones"], r["runs_ok"]) for r in rows] == [(1, 3), (2, 3)]


def test_a_fresh_sweep_never_writes_over_another_studys_folder(tiny_results, capsys):
    d = tiny_results["vins"]
    for f in (d / "runs").rglob("*"):  # only the study's files remain, no run
        if f.is_file():
            f.unlink()
    before = _snapshot(d)
    _refused(["vo", "--out", str(d), "--runs", "1", "--duration", "1", *NO_PROGRESS], capsys, "vins-marginalization")
    assert _snapshot(d) == before


def _toy(out, **kw):
    params = kw.pop("params", {"variants": ["consistent"], "n_steps": 5})
    return run_sweep(toy_task_of, out, variants=params["variants"], n_runs=1, seed=kw.pop("seed", 7), workers=1,
                     progress=False, params=params, config=kw.pop("config", {"experiment": "toy"}), **kw)


def test_run_sweep_verifies_before_writing(tmp_path):
    with pytest.raises(ResumeError, match="no sweep.json|nothing to resume"):
        _toy(tmp_path / "none", resume=True)
    assert not (tmp_path / "none").exists()
    out = tmp_path / "toy"
    _toy(out)
    before = _snapshot(out)
    with pytest.raises(ResumeError, match="n_steps"):
        _toy(out, resume=True, params={"variants": ["consistent"], "n_steps": 6})
    with pytest.raises(ResumeError, match="seed"):
        _toy(out, resume=True, seed=8)
    with pytest.raises(ResumeError, match="'other'"):
        _toy(out, resume=True, config={"experiment": "other"})
    assert _snapshot(out) == before
    res = _toy(out, resume=True, params={"variants": ["consistent", "flaky"], "n_steps": 5})
    assert res.summary["variants"]["flaky"]["runs_ok"] == 1
