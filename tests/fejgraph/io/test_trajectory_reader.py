"""One trajectory reader (fejgraph.io), read once before a VINS sweep starts, with plausibility
checks naming the line: a bad file is one exit-2 error, not N failed runs."""
import gzip

import numpy as np
import pytest

from fejgraph.cli.main import main
from fejgraph.errors import DataFormatError
from fejgraph.io import read_euroc_csv, read_tum
from fejgraph.io.plausibility import Plausibility
from sims.trajectory import SplineTrajectory

VINS = ["vins", "--runs", "2", "--duration", "1", "--policies", "keep", "--fej", "on", "--clones", "1",
        "--references", "none", "--no-progress", "--workers", "1"]


def smooth_tum(n: int = 200, rate_hz: float = 20.0, t0: float = 1521753105.0) -> list[str]:
    """A plausible TUM trajectory: a 3 m circle at 0.6 rad/s, heading along the motion."""
    t = t0 + np.arange(n) / rate_hz
    a = 0.6 * (t - t0)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for ti, ai in zip(t, a):
        h = 0.5 * (ai + np.pi / 2)
        lines.append(f"{ti:.6f} {3 * np.cos(ai):.6f} {3 * np.sin(ai):.6f} 1.0 0 0 {np.sin(h):.9f} {np.cos(h):.9f}")
    return lines


def _write(path, lines, **edits):
    for i, line in edits.items():
        lines[int(i[1:])] = line
    path.write_text("\n".join(lines) + "\n")
    return path


def _spiked(lines, k, dx):
    f = lines[k].split()
    f[1] = repr(float(f[1]) + dx)
    return " ".join(f)


def _ns(lines):
    out = lines[:1]
    for line in lines[1:]:
        f = line.split()
        out.append(" ".join([str(int(round(float(f[0]) * 1e9)))] + f[1:]))
    return out


@pytest.mark.parametrize("kind, line, words", [
    ("spike", 52, "faster than"),       # lines[k] is line k + 1 of the file
    ("jolt", 52, "accelerates"),
    ("nanoseconds", 2, "not in seconds"),
    ("milliseconds", None, "median time step"),
    ("gap", 102, "without a pose"),
])
def test_implausible_motion_is_refused_naming_the_line(kind, line, words, tmp_path):
    lines = smooth_tum()
    if kind == "spike":
        lines[51] = _spiked(lines, 51, 1e6)
    elif kind == "jolt":  # 0.4 m in one step: 8 m/s, plausible as a speed, not as a change of it
        lines[51] = _spiked(lines, 51, 0.4)
    elif kind == "nanoseconds":
        lines = _ns(lines)
    elif kind == "milliseconds":
        lines = [lines[0]] + [" ".join([repr(float(x.split()[0]) * 1e3 - 1.5e12)] + x.split()[1:]) for x in lines[1:]]
    else:  # 30 s without a pose
        lines = lines[:101] + [" ".join([repr(float(x.split()[0]) + 30.0)] + x.split()[1:]) for x in lines[101:]]
    p = _write(tmp_path / "traj.txt", lines)
    with pytest.raises(DataFormatError, match=words) as e:
        read_tum(p)
    assert e.value.line == line and "traj.txt" in str(e.value)
    with pytest.raises(DataFormatError, match=words):
        SplineTrajectory.from_tum(p)  # the simulator reads through the same reader
    read_tum(p, plausibility=None)  # the checks can be turned off
    if kind == "jolt":
        read_tum(p, plausibility=Plausibility(max_accel_mps2=1e4))


def test_euroc_layout_is_checked_too(tmp_path):
    rows = ["#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"]
    for k in range(50):
        rows.append(f"{1403715273262142976 + k * 50_000_000},{0.05 * k},0,1,1,0,0,0")
    rows[20] = rows[20].replace(f",{0.05 * 19},0,1,", ",1000000.0,0,1,")
    p = tmp_path / "data.csv"
    p.write_text("\n".join(rows) + "\n")
    with pytest.raises(DataFormatError, match="faster than") as e:
        read_euroc_csv(p)
    assert e.value.line == 21 and e.value.field == "p_RS_R_x p_RS_R_y p_RS_R_z"


def test_byte_order_mark_is_read_as_without(tmp_path):
    lines = smooth_tum(30)
    plain = _write(tmp_path / "plain.txt", list(lines))
    bom = tmp_path / "bom.txt"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    a, b = read_tum(plain), read_tum(bom)
    np.testing.assert_array_equal(a.stamps, b.stamps)
    np.testing.assert_array_equal(a.positions, b.positions)


@pytest.mark.parametrize("kind, words", [("gzip", "gzip-compressed"), ("binary", "binary"),
                                         ("latin-1", "not UTF-8"), ("spike", "faster than"),
                                         ("nanoseconds", "not in seconds"), ("missing", "cannot read")])
def test_vins_with_a_bad_trajectory_is_one_error_before_any_run(kind, words, tmp_path, capsys):
    good = "\n".join(smooth_tum()) + "\n"
    p = tmp_path / "traj.txt"
    if kind == "gzip":
        p.write_bytes(gzip.compress(good.encode()))
    elif kind == "binary":
        p.write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    elif kind == "latin-1":
        p.write_bytes(("# trajectoire enregistrée\n" + good).encode("latin-1"))
    elif kind == "spike":
        lines = smooth_tum()
        lines[51] = _spiked(lines, 51, 1e6)
        _write(p, lines)
    elif kind == "nanoseconds":
        _write(p, _ns(smooth_tum()))
    out = tmp_path / "out"
    assert main([*VINS, "--trajectory", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and words in err and "traj.txt" in err, err
    assert not (out / "runs").exists()


def test_vins_reads_a_good_trajectory_once(tmp_path, monkeypatch, capsys):
    import fejgraph.io.trajectory as io_traj
    import sims.vins_experiment as ve

    calls = []
    real = io_traj.read_tum
    monkeypatch.setattr(io_traj, "read_tum", lambda *a, **k: calls.append(a) or real(*a, **k))
    ve._trajectory.cache_clear()
    p = _write(tmp_path / "traj.txt", smooth_tum())
    try:
        assert main([*VINS, "--trajectory", str(p), "--out", str(tmp_path / "out")]) == 0
    finally:
        ve._trajectory.cache_clear()
    assert len(calls) == 1  # two runs: read once, before the sweep
