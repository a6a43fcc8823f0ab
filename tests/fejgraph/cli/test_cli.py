"""CLI smoke matrix: every command on tiny settings, through ``main([...])`` and the installed script."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fejgraph.cli.main import build_parser, main
from sims.montecarlo import SUMMARY_KEYS

from tests.helpers import REPO_ROOT

VARIANT_KEYS = set(SUMMARY_KEYS) | {"runs_ok", "runs_failed"}
TIMING_KEYS = {"step_ms_median", "step_ms_p95"}
SMALL = ["--runs", "1", "--duration", "3", "--variants", "fej,standard", "--workers", "1", "--seed", "3",
         "--no-progress"]


@pytest.fixture(scope="module")
def vo_dir(tmp_path_factory) -> Path:
    """One tiny ``fejgraph vo`` run shared by the tests below (about 3 s)."""
    out = tmp_path_factory.mktemp("cli") / "vo"
    assert main(["vo", *SMALL, "--out", str(out)]) == 0
    return out


def _strip_timing(summary: dict) -> dict:
    s = json.loads(json.dumps(summary))
    for entry in s["variants"].values():
        for k in TIMING_KEYS:
            entry.pop(k, None)
    s["config"].pop("machine", None)
    return s


def test_vo_writes_summary_runs_and_figures(vo_dir, capsys):
    summary = json.loads((vo_dir / "summary.json").read_text())
    assert set(summary) >= {"config", "variants"}
    assert set(summary["variants"]) == {"fej", "standard"}
    for name, entry in summary["variants"].items():
        assert set(entry) == VARIANT_KEYS, name
        assert entry["runs_ok"] == 1 and entry["runs_failed"] == 0
        assert entry["anees"] is not None and np.isfinite(entry["anees"])
    cfg = summary["config"]
    assert cfg["camera"] == "stereo" and cfg["duration_s"] == 3.0 and cfg["variants"] == ["fej", "standard"]
    assert cfg["montecarlo"]["seed"] == 3 and cfg["montecarlo"]["n_runs"] == 1
    for name in ("fej", "standard"):
        with np.load(vo_dir / "runs" / name / "run_0.npz") as z:
            n = len(z["t"])
            assert n == 16  # 3 s at 5 Hz, both ends
            assert z["T_true"].shape == (n, 4, 4) and z["T_est"].shape == (n, 4, 4) and z["P"].shape == (n, 6, 6)
            assert np.all(np.isfinite(z["T_est"])) and np.all(np.isfinite(z["P"]))
    for f in ("consistency.png", "nees_components.png", "trajectories.png", "summary.md", "summary.csv"):
        assert (vo_dir / f).stat().st_size > 0, f
    csv_lines = (vo_dir / "summary.csv").read_text().splitlines()
    assert csv_lines[0].startswith("variant,anees,") and len(csv_lines) == 3


def test_report_regenerates_identically(vo_dir, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(vo_dir, out)
    before = json.loads((out / "summary.json").read_text())
    written = {f: (out / f).read_bytes() for f in ("summary.md", "summary.csv", "consistency.png", "nees_components.png")}
    for f in ("summary.json", *written):
        (out / f).unlink()
    assert main(["report", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "fej" in printed and "ANEES" in printed
    after = json.loads((out / "summary.json").read_text())
    assert _strip_timing(after) == _strip_timing(before)
    assert after == before  # step times come from the saved runs too
    for f, data in written.items():  # the tables and the figures too, byte for byte
        assert (out / f).read_bytes() == data, f


def test_vo_refuses_a_used_folder_and_resumes(vo_dir, capsys):
    assert main(["vo", *SMALL, "--out", str(vo_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--resume" in err and "Traceback" not in err
    before = (vo_dir / "runs" / "fej" / "run_0.npz").stat().st_mtime_ns
    assert main(["vo", "--resume", str(vo_dir), "--workers", "1", "--no-progress"]) == 0  # settings from sweep.json
    assert (vo_dir / "runs" / "fej" / "run_0.npz").stat().st_mtime_ns == before  # nothing rerun
    assert "standard" in capsys.readouterr().out


def test_vo_room_options_reach_the_runs_and_survive_resume(vo_dir, tmp_path, capsys):
    out = tmp_path / "inward"
    assert main(["vo", *SMALL, "--camera-direction", "inward", "--wall-offset", "2", "--out", str(out)]) == 0
    assert "camera_direction inward, wall_offset_m 2.0" in capsys.readouterr().err
    cfg = json.loads((out / "summary.json").read_text())["config"]
    assert cfg["vo_room"]["camera_direction"] == "inward" and cfg["vo_room"]["wall_offset_m"] == 2.0
    assert cfg["montecarlo"]["params"]["room"] == {"camera_direction": "inward", "wall_offset_m": 2.0}
    with np.load(out / "runs" / "fej" / "run_0.npz") as a, np.load(vo_dir / "runs" / "fej" / "run_0.npz") as b:
        # same seeds and circle, camera turned by 180 degrees about its vertical axis
        assert np.allclose(a["T_true"][:, :3, 3], b["T_true"][:, :3, 3])
        assert np.allclose(a["T_true"][:, :3, 2], -b["T_true"][:, :3, 2])
    before = (out / "runs" / "fej" / "run_0.npz").stat().st_mtime_ns
    assert main(["vo", "--resume", str(out), "--runs", "1", "--workers", "1", "--no-progress"]) == 0
    assert "camera_direction inward" in capsys.readouterr().err  # taken from sweep.json
    assert (out / "runs" / "fej" / "run_0.npz").stat().st_mtime_ns == before
    # a room the circle does not fit in is refused before anything is written
    assert main(["vo", *SMALL, "--wall-offset", "9", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "does not fit" in err and "Traceback" not in err and not (tmp_path / "bad").exists()


@pytest.mark.parametrize("argv, needle", [
    (["vo", "--variants", "fej,nonsense", "--out", "never-written"], "nonsense"),
    (["report", "does/not/exist"], "does/not/exist"),
])
def test_errors_exit_2_with_one_line(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "never-written").exists()


def test_installed_script_bad_variant(tmp_path):
    """The console script itself: exit code 2, one line on stderr, no traceback."""
    exe = Path(sys.executable).with_name("fejgraph")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "fejgraph.cli.main"]
    p = subprocess.run(cmd + ["vo", "--variants", "bogus", "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "bogus" in p.stderr, p.stderr
    assert p.stdout == ""


def test_every_command_has_help(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"vo", "report", "nullspace"} <= set(sub.choices)
    for name in sub.choices:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0


@pytest.mark.parametrize("problem", ["vo-stereo"])
def test_nullspace_json(problem, capsys):
    assert main(["nullspace", "--problem", problem, "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert isinstance(result, dict) and "world" in result
    assert result["batch"] == 6 and result["fej"] == 6 and result["standard"] == 3


def test_ci_runs_exactly_the_readme_commands():
    root = REPO_ROOT
    readme = (root / "README.md").read_text().splitlines()
    start = readme.index("```bash")
    commands = readme[start + 1:readme.index("```", start + 1)]
    assert len(commands) == 2 and commands[0].startswith("python3 -m venv .venv") and "fejgraph vo" in commands[0]
    ci = (root / ".ci" / "run").read_text().splitlines()
    for cmd in commands:
        assert any(line.startswith(cmd) for line in ci), cmd


def test_variant_failure_is_recorded_and_others_run(monkeypatch):
    import sims.vo_experiment as ve
    from sims.montecarlo import RunFailure
    from fejgraph.metrics import RunRecord

    real = ve.make_vo_backend

    def flaky(variant, *a, **kw):
        if variant.value == "standard":
            raise RuntimeError("standard blew up")
        return real(variant, *a, **kw)

    monkeypatch.setattr(ve, "make_vo_backend", flaky)
    out = ve.vo_task(0, 1, 2, camera="stereo", duration_s=1.0, variants=["fej", "standard"])
    assert isinstance(out["fej"], RunRecord) and isinstance(out["standard"], RunFailure)
    assert "standard blew up" in out["standard"].error


def test_vo_task_only_one_variant_equals_it_in_the_whole_run():
    from sims.vo_experiment import vo_task

    whole = vo_task(0, 1, 2, camera="stereo", duration_s=1.5, variants=["fej", "standard"])
    alone = vo_task(0, 1, 2, camera="stereo", duration_s=1.5, variants=["fej", "standard"], only=("standard",))
    assert set(alone) == {"standard"}
    for name in ("T_est", "P", "T_true"):
        assert np.array_equal(getattr(alone["standard"], name), getattr(whole["standard"], name)), name


def test_a_study_without_gtsams_back_ends_fails_before_it_starts(monkeypatch, tmp_path):
    import sims.vo_experiment as ve
    from fejgraph.backends import BackendError

    monkeypatch.setitem(sys.modules, "fejgraph.backends.gtsam_vo", None)  # import now fails
    with pytest.raises(BackendError, match="gtsam_vo"):
        ve.run_vo_study(ve.VoStudyConfig(duration_s=1.0, variants="lock-incremental", batch_backend="smoother"),
                        runs=1, out_dir=tmp_path / "unused", workers=1)
    assert not (tmp_path / "unused").exists()


def test_version_prints_the_installed_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"fejgraph {version('fejgraph')}"


def test_sweeps_refuse_to_resume_on_a_removed_core(tmp_path):
    """A sweep saved on the removed kernels core (no core in its parameters, or "kernels") names the version
    that can resume it; one saved on this core resumes."""
    import json

    from sims.vins_experiment import VinsStudyConfig, run_vins_study
    from sims.vins_experiment import saved_study_settings as vins_saved
    from fejgraph.errors import FejgraphError
    from sims.vo_experiment import VoStudyConfig, run_vo_study
    from sims.vo_experiment import saved_study_settings as vo_saved

    run_vo_study(VoStudyConfig(duration_s=0.6, variants="fej"), runs=1, out_dir=tmp_path / "vo", workers=1,
                 progress=False)
    cfg = VinsStudyConfig(policies=("keep",), fej=(True,), clones=(1,), duration_s=0.6, references=())
    run_vins_study(cfg, 1, 0, tmp_path / "vins", workers=1, progress=False)
    assert vo_saved(tmp_path / "vo")["camera"] == "stereo" and vins_saved(tmp_path / "vins")["policies"] == ("keep",)
    for name, saved, where in (("vo", vo_saved, ("montecarlo", "params")), ("vins", vins_saved, ())):
        path = tmp_path / name / "sweep.json"
        for core in (None, "kernels"):
            sweep = json.loads(path.read_text())
            d = sweep["config"]
            for k in where:
                d = d[k]
            if core is None:
                d.pop("core")
            else:
                d["core"] = core
            path.write_text(json.dumps(sweep))
            with pytest.raises(FejgraphError, match=r"'kernels' core .*git checkout 4be556b"):
                saved(tmp_path / name)
