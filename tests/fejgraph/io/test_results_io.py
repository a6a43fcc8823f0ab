"""Results files: every reader validates what it loads, report/view/resume name a bad file and go on,
every writer is atomic."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from fejgraph.cli.main import main
from fejgraph.errors import DataFormatError
from sims.montecarlo import load_failures, load_runs

from tests.helpers import REPO_ROOT as ROOT


def _truncate(path: Path, n: int = 100) -> None:
    path.write_bytes(path.read_bytes()[:n])


def _one_line_naming(err: str, *needles: str) -> None:
    assert "Traceback" not in err, err
    for needle in needles:
        lines = [ln for ln in err.splitlines() if needle in ln]
        assert len(lines) == 1, (needle, err)


def _with(path: Path, **changes) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez(path, **arrays)


@pytest.mark.parametrize("change, field", [
    (lambda z: {"T_est": np.full_like(z["T_est"], np.nan)}, "T_est"),
    (lambda z: {"P": z["P"][:-1]}, "P"),
    (lambda z: {"t": z["t"][::-1].copy()}, "t"),
    (lambda z: {"step_ms": np.full(len(z["t"]), np.inf)}, "step_ms"),
    (lambda z: {"T_true": np.zeros((len(z["t"]), 3, 3))}, "T_true"),
])
def test_run_reader_validates_shape_finiteness_and_order(tiny_results, change, field):
    path = tiny_results["vo"] / "runs" / "fej" / "run_1.npz"
    with np.load(path) as z:
        _with(path, **change(z))
    with pytest.raises(DataFormatError, match=rf"run_1\.npz, field '{field}'"):
        load_runs(tiny_results["vo"])
    bad = []
    recs = load_runs(tiny_results["vo"], unreadable=bad)
    assert [len(recs["fej"]), len(recs["standard"])] == [1, 2] and [b.path.name for b in bad] == ["run_1.npz"]


@pytest.mark.parametrize("damage", ["truncated", "empty", "not-json"])
def test_report_names_the_bad_file_and_summarizes_the_rest(tiny_results, damage, capsys):
    d = tiny_results["vo"]
    (d / "runs" / "fej" / "run_1.failed.json").write_text("{")  # a corrupt failure record beside it
    bad = d / "runs" / "fej" / "run_0.npz"
    if damage == "truncated":
        _truncate(bad)
    elif damage == "empty":
        bad.write_bytes(b"")
    else:
        bad.write_text('{"not": "an npz"}')
    assert main(["report", str(d)]) == 0
    err = capsys.readouterr().err
    _one_line_naming(err, "run_0.npz", "run_1.failed.json")
    summary = json.loads((d / "summary.json").read_text())
    assert summary["variants"]["fej"]["runs_ok"] == 1 and summary["variants"]["standard"]["runs_ok"] == 2
    assert sorted(Path(u["file"]).name for u in summary["unreadable"]) == ["run_0.npz", "run_1.failed.json"]
    assert "run_0.npz" in (d / "summary.md").read_text()


def test_vins_report_names_the_bad_file(tiny_results, capsys):
    d = tiny_results["vins"]
    (bad,) = (d / "runs").glob("*/run_1.npz")
    _truncate(bad)
    assert main(["report", str(d)]) == 0
    _one_line_naming(capsys.readouterr().err, "run_1.npz")
    (row,) = json.loads((d / "summary.json").read_text())["rows"]
    assert row["runs_ok"] == 1


def test_report_with_a_corrupt_sweep_json_names_it_and_goes_on(tiny_results, capsys):
    d = tiny_results["vo"]
    (d / "sweep.json").write_text('{"config": ')
    assert main(["report", str(d)]) == 0
    _one_line_naming(capsys.readouterr().err, "sweep.json")
    assert json.loads((d / "summary.json").read_text())["variants"]["fej"]["runs_ok"] == 2


def test_resume_reruns_a_truncated_run_and_says_so(tiny_results, capsys):
    d = tiny_results["vo"]
    path = d / "runs" / "standard" / "run_1.npz"
    with np.load(path) as z:
        before = {k: z[k] for k in ("t", "T_true", "T_est", "P")}
    _truncate(path)
    (d / "runs" / "fej" / "run_0.npz").write_bytes(b"")
    assert main(["vo", "--resume", str(d), "--workers", "1", "--no-progress"]) == 0
    err = capsys.readouterr().err
    _one_line_naming(err, "standard/run_1.npz", "fej/run_0.npz")
    assert re.search(r"standard/run_1\.npz.*(running|run) it again", err)
    (rec,) = load_runs(d, ["standard"], [1])["standard"]
    for k, v in before.items():  # the same seeds: the same run again
        np.testing.assert_allclose(getattr(rec, k), v, rtol=0, atol=1e-9)
    assert json.loads((d / "summary.json").read_text())["unreadable"] == []


def test_failed_record_that_cannot_be_read_is_run_again_on_resume(tiny_results, capsys):
    d = tiny_results["vo"]
    (d / "runs" / "fej" / "run_1.npz").unlink()
    (d / "runs" / "fej" / "run_1.failed.json").write_text("[1, 2")
    assert main(["vo", "--resume", str(d), "--workers", "1", "--no-progress"]) == 0
    _one_line_naming(capsys.readouterr().err, "run_1.failed.json")
    assert (d / "runs" / "fej" / "run_1.npz").is_file() and not (d / "runs" / "fej" / "run_1.failed.json").exists()
    assert load_failures(d) == {"fej": [], "standard": []}


def test_view_names_the_bad_file_and_replays_the_rest(tiny_results, tmp_path, capsys):
    d = tiny_results["vo"]
    _truncate(d / "runs" / "fej" / "run_0.npz")
    rrd = tmp_path / "replay.rrd"
    assert main(["view", str(d), "--save", str(rrd)]) == 0
    err = capsys.readouterr().err
    _one_line_naming(err, "run_0.npz")
    assert "standard" in err
    # the recording holds the readable run, every step of it, and nothing of the bad one
    from fejgraph.metrics import nees, pose_errors
    from fejgraph.viz.viewer import load_results_run
    from tests.helpers.rerun import column, read_rrd

    std = load_results_run(d / "runs" / "standard" / "run_0.npz")
    got = read_rrd(rrd)
    assert sorted(got["/metrics/standard/nees"]["steps"]) == list(range(len(std)))
    logged = np.array([x[0] for x in column(got["/metrics/standard/nees"], "Scalars:scalars")])
    np.testing.assert_allclose(logged, nees(pose_errors(std.T_est, std.T_true), std.P), rtol=1e-9, atol=1e-12)
    assert not [e for e in got if "/fej" in e]


def test_view_of_only_bad_files_is_one_error(tiny_results, tmp_path, capsys):
    d = tiny_results["vo"]
    for v in ("fej", "standard"):
        (d / "runs" / v / "run_0.npz").write_bytes(b"")
    assert main(["view", str(d), "--save", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "run_0.npz" in err and "Traceback" not in err


#: Calls that write a file in place (a killed process leaves half a file). Only the results-I/O
#: module may call them, on its temporary files.
_IN_PLACE = re.compile(r"\.write_text\(|\.write_bytes\(|\.savefig\(|np\.savez|json\.dump\(|open\([^)]*[\"'][wa]b?[\"']")


def test_every_writer_goes_through_the_atomic_results_io():
    offenders = []
    for pkg in ("fejgraph", "sims", "custom_factors"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            if f.relative_to(ROOT).as_posix() == "fejgraph/io/results.py":
                continue
            for i, line in enumerate(f.read_text().splitlines(), 1):
                if _IN_PLACE.search(line.split("#")[0]):
                    offenders.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    assert offenders == []


def test_atomic_writer_keeps_the_old_file_when_writing_fails(tmp_path):
    from fejgraph.io.results import atomic_write, write_json

    path = tmp_path / "summary.json"
    write_json(path, {"a": 1})

    def fails(f):
        f.write('{"a": ')
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, fails)
    assert json.loads(path.read_text()) == {"a": 1} and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
