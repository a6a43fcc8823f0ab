"""A sweep killed with SIGKILL leaves no worker behind, and its folder resumes to the summary of
an uninterrupted sweep, even with a saved run truncated."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from fejgraph.cli.main import main

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc (Linux)")

TIMING = ("step_ms_median", "step_ms_p95")


def _children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is ``pid``."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"


def _wait(cond, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = cond()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _kill_and_check_workers(proc: subprocess.Popen, workers: list[int]) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    try:
        _wait(lambda: not any(_alive(w) for w in workers), 20, "the workers to exit after their parent died")
    finally:
        for w in workers:  # never leave one behind, even when the test fails
            if _alive(w):
                os.kill(w, signal.SIGKILL)


SLOW_SWEEP = textwrap.dedent("""
    import sys, time
    from sims.montecarlo import run_sweep

    def slow(run_index, map_seed, noise_seed):
        time.sleep(60)

    run_sweep(slow, sys.argv[1], variants=["a"], n_runs=4, seed=0, workers=2, progress=False)
""")


def test_pool_workers_exit_when_the_sweep_process_is_killed(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", SLOW_SWEEP, str(tmp_path / "out")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        workers = _wait(lambda: (c if len(c := _children(proc.pid)) >= 2 else None), 120, "two pool workers")
    except AssertionError:
        proc.kill()
        raise AssertionError(proc.communicate()[1].decode()[-2000:]) from None
    _kill_and_check_workers(proc, workers)


def _strip(summary: dict) -> dict:
    s = json.loads(json.dumps(summary))
    for entry in s["variants"].values():
        for k in TIMING:
            entry.pop(k)
    return s


def test_killed_sweep_truncated_run_resumes_to_the_uninterrupted_summary(tmp_path, capsys):
    args = ["vo", "--runs", "2", "--duration", "2", "--variants", "fej,standard", "--seed", "5", "--no-progress"]
    killed = tmp_path / "killed"
    exe = Path(sys.executable).with_name("fejgraph")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "fejgraph.cli.main"]
    proc = subprocess.Popen(cmd + args + ["--workers", "2", "--out", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        first = _wait(lambda: next(iter((killed / "runs").glob("*/run_*.npz")), None) if (killed / "runs").is_dir()
                      else None, 180, "the first saved run")
        workers = _children(proc.pid)
    except AssertionError:
        proc.kill()
        raise AssertionError(proc.communicate()[1].decode()[-2000:]) from None
    _kill_and_check_workers(proc, workers)
    assert workers, "the sweep had finished before it was killed: nothing tested"
    saved = sorted(p.relative_to(killed).as_posix() for p in (killed / "runs").glob("*/run_*.npz"))
    assert 1 <= len(saved) < 4, saved  # killed in the middle
    first.write_bytes(first.read_bytes()[: first.stat().st_size // 2])  # a run cut in half

    assert main(["vo", "--resume", str(killed), "--workers", "2", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert f"{first.parent.name}/{first.name}" in err and "running it again" in err, err
    whole = tmp_path / "whole"
    assert main(args + ["--workers", "1", "--out", str(whole)]) == 0
    a, b = (json.loads((d / "summary.json").read_text()) for d in (killed, whole))
    assert _strip(a) == _strip(b)
    assert a["unreadable"] == [] and all(v["runs_ok"] == 2 for v in a["variants"].values())
