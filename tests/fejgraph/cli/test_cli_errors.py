"""Ordinary mistakes on the command line give one line on stderr and exit code 2, never a
traceback; outputs are checked before anything is computed."""
from pathlib import Path

import pytest

from fejgraph.cli.main import main

TINY_VO = ["--runs", "1", "--duration", "1", "--variants", "fej", "--workers", "1", "--no-progress"]
TINY_VINS = ["--runs", "1", "--duration", "1", "--policies", "keep", "--fej", "on", "--clones", "1",
             "--references", "none", "--no-progress"]
EUROC = ["--variants", "eqvio", "--duration", "2", "--no-figures"]


def _one_error(argv, capsys, *needles, announced: bool = False) -> str:
    """Run; exit 2 with exactly one stderr line, so nothing was computed or announced before it
    (``announced``: an error met while running, after the command's one announcing line)."""
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own checks
        code = e.code
    assert code == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    if announced:
        head, err = err.split("\n", 1)
        assert " error: " not in head and "\n" not in err, cap.err
    assert len(err.splitlines()) == 1 and "Traceback" not in err and " error: " in err, cap.err
    for n in needles:
        assert n in err, (n, err)
    assert cap.out == ""
    return err


@pytest.fixture
def a_file(tmp_path) -> Path:
    f = tmp_path / "a-file"
    f.write_text("not a folder\n")
    return f


@pytest.mark.parametrize("cmd", [["vo", *TINY_VO], ["vins", *TINY_VINS], ["kitti", "--variants", "fej", "--max-pose", "5"],
                                 ["euroc", *EUROC]])
@pytest.mark.parametrize("where", ["file", "under-file", "unwritable"])
def test_an_output_folder_that_cannot_be_written_is_refused_first(cmd, where, a_file, capsys):
    out = {"file": a_file, "under-file": a_file / "sub", "unwritable": Path("/proc/fejgraph-cannot-write")}[where]
    _one_error([*cmd, "--out", str(out)], capsys, str(out))
    assert a_file.read_text() == "not a folder\n"


@pytest.mark.parametrize("cmd", [["view", "{vo}"], ["vo", *TINY_VO, "--out", "{tmp}/x", "--rerun"],
                                 ["vins", *TINY_VINS, "--out", "{tmp}/y", "--rerun"],
                                 ["euroc", *EUROC, "--out", "{tmp}/z", "--rerun"]])
@pytest.mark.parametrize("where", ["folder", "under-file"])
def test_a_recording_that_cannot_be_written_is_refused_first(cmd, where, tiny_results, a_file, tmp_path, capsys):
    save = tmp_path if where == "folder" else a_file / "x.rrd"
    argv = [c.format(vo=tiny_results["vo"], tmp=tmp_path) for c in cmd] + ["--save", str(save)]
    _one_error(argv, capsys, str(save))
    assert not any((tmp_path / d).exists() for d in ("x", "y", "z"))


@pytest.mark.parametrize("cmd", [["vo", *TINY_VO], ["vins", *TINY_VINS]])
def test_a_negative_seed_is_refused(cmd, tmp_path, capsys):
    _one_error([*cmd, "--seed", "-1", "--out", str(tmp_path / "x")], capsys, "--seed")
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("address, needle", [("tcp://127.0.0.1:1", "127.0.0.1:1"), ("localhost", "tcp://HOST:PORT")])
def test_an_unreachable_or_malformed_scheduler_is_one_error(address, needle, tmp_path, capsys):
    import dask
    import distributed  # noqa: F401 - loads its config defaults first: config.set's exit would drop them

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):  # the default waits 30 s
        _one_error(["vo", *TINY_VO, "--scheduler", address, "--out", str(tmp_path / "x")], capsys, needle,
                   announced=address.startswith("tcp://"))
    assert not (tmp_path / "x" / "runs").exists()


def test_resume_with_malformed_sweep_json_is_one_error(tiny_results, capsys):
    d = tiny_results["vo"]
    (d / "sweep.json").write_text('{"config": {"experiment": "vo-room",')
    _one_error(["vo", "--resume", str(d), "--workers", "1", "--no-progress"], capsys, "sweep.json")


@pytest.mark.parametrize("argv, needle", [
    (["vo", "--runs", "0"], "--runs"),
    (["vins", "--fej", "maybe"], "--fej"),
    (["nullspace", "--problem", "nope"], "nope"),
    (["vo", "--no-such-option"], "--no-such-option"),
])
def test_usage_errors_are_one_line(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "--help" in err, err


def test_an_os_error_while_running_is_one_error(monkeypatch, tmp_path, capsys):
    import sims.vo_experiment as ve

    def disk_full(*a, **k):
        raise OSError(28, "No space left on device", str(tmp_path / "x" / "summary.json"))

    monkeypatch.setattr(ve, "run_vo_study", disk_full)
    _one_error(["vo", *TINY_VO, "--out", str(tmp_path / "x")], capsys, "No space left on device", "summary.json",
               announced=True)
