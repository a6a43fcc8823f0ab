"""Trajectory file I/O: TUM / EuRoC CSV / KITTI round trips, the shipped reference files, malformed files."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fejgraph import data
from fejgraph.errors import DataFormatError
from fejgraph.io import (
    Trajectory,
    read_euroc_csv,
    read_kitti_poses,
    read_tum,
    write_euroc_csv,
    write_kitti_poses,
    write_tum,
)

GORE, EUROC_GT = data.path("gore"), data.path("euroc-v1_01-gt")


def random_traj(n=50, seed=0, t0=1403715273.26214) -> Trajectory:
    rng = np.random.default_rng(seed)
    stamps = t0 + np.cumsum(rng.uniform(0.01, 0.1, n))
    return Trajectory(stamps, rng.normal(0, 5, (n, 3)), Rotation.random(n, random_state=seed).as_quat())


def same_rotations(qa, qb, atol=1e-12):
    return np.allclose(np.abs(np.sum(qa * qb, axis=1)), 1.0, atol=atol)


def test_trajectory_poses_roundtrip():
    tr = random_traj()
    back = Trajectory.from_poses(tr.stamps, tr.poses())
    assert tr.poses().shape == (50, 4, 4)
    np.testing.assert_allclose(back.positions, tr.positions)
    assert same_rotations(back.quats_xyzw, tr.quats_xyzw)


def test_tum_roundtrip_exact(tmp_path):
    tr = random_traj()
    write_tum(tmp_path / "a.txt", tr)
    back = read_tum(tmp_path / "a.txt", plausibility=None)  # random poses: not a motion
    np.testing.assert_array_equal(back.stamps, tr.stamps)
    np.testing.assert_array_equal(back.positions, tr.positions)
    np.testing.assert_allclose(back.quats_xyzw, tr.quats_xyzw, atol=1e-15)


def test_euroc_csv_roundtrip(tmp_path):
    tr = random_traj()
    write_euroc_csv(tmp_path / "data.csv", tr)
    back = read_euroc_csv(tmp_path / "data.csv", plausibility=None)
    np.testing.assert_array_equal(back.stamps, tr.stamps)  # exact through integer nanoseconds
    np.testing.assert_array_equal(back.positions, tr.positions)
    np.testing.assert_allclose(back.quats_xyzw, tr.quats_xyzw, atol=1e-15)
    first = (tmp_path / "data.csv").read_text().splitlines()[1].split(",")
    assert first[0].isdigit() and float(first[4]) == tr.quats_xyzw[0, 3]  # ns stamp, w first


def test_euroc_csv_real_header_and_extra_columns(tmp_path):
    p = tmp_path / "data.csv"
    p.write_text(
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
        "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1]\n"
        "1403715273262142976,0.878612,2.142470,0.947262,0.060514,-0.828459,-0.058956,-0.553641,0.0,0.0,0.0\n"
        "1403715273267142912,0.878628,2.142440,0.947252,0.060515,-0.828470,-0.058980,-0.553622,0.0,0.0,0.0\n"
    )
    tr = read_euroc_csv(p)
    assert tr.stamps[0] == pytest.approx(1403715273.262142976, abs=1e-6)
    np.testing.assert_allclose(tr.quats_xyzw[0], np.array([-0.828459, -0.058956, -0.553641, 0.060514]), atol=1e-5)


def test_kitti_roundtrip(tmp_path):
    tr = random_traj()
    write_kitti_poses(tmp_path / "00.txt", tr, times_path=tmp_path / "times.txt")
    back = read_kitti_poses(tmp_path / "00.txt", times_path=tmp_path / "times.txt", plausibility=None)
    np.testing.assert_array_equal(back.stamps, tr.stamps)
    np.testing.assert_allclose(back.positions, tr.positions, atol=1e-12)
    assert same_rotations(back.quats_xyzw, tr.quats_xyzw)
    idx = read_kitti_poses(tmp_path / "00.txt")
    np.testing.assert_array_equal(idx.stamps, np.arange(50.0))


def test_read_gore_with_extra_columns():
    tr = read_tum(GORE)
    assert len(tr) == 3445
    assert tr.stamps[-1] - tr.stamps[0] == pytest.approx(172.2, abs=0.05)
    path_len = np.linalg.norm(np.diff(tr.positions, axis=0), axis=1).sum()
    assert path_len == pytest.approx(227.8, abs=0.5)
    np.testing.assert_allclose(np.linalg.norm(tr.quats_xyzw, axis=1), 1.0, atol=1e-12)


def test_read_euroc_groundtruth():
    tr = read_tum(EUROC_GT)
    assert len(tr) == 2895 and tr.stamps[0] == pytest.approx(1403715273.26214)
    assert np.all(np.diff(tr.stamps) > 0)


TUM_OK = "# timestamp tx ty tz qx qy qz qw\n1.0 0 0 0 0 0 0 1\n\n2.0 1 0 0 0 0 0 1\n3.0 2 0 0 0 0 0 1\n"


@pytest.mark.parametrize(
    "line3, field, words",
    [
        ("2.0 1 0 0 0 0 0", "qw", "missing column"),
        ("2.0 1 0 zero 0 0 0 1", "tz", "not a number"),
        ("2.0 1 0 nan 0 0 0 1", "tz", "not finite"),
        ("2.0 1 0 0 0 0 inf 1", "qz", "not finite"),
        ("2.0 1 0 0 0 0 0 1.01", "qx qy qz qw", "quaternion norm"),
        ("0.5 1 0 0 0 0 0 1", "timestamp", "non-increasing"),
        ("1.0 1 0 0 0 0 0 1", "timestamp", "non-increasing"),
    ],
)
def test_tum_malformed(tmp_path, line3, field, words):
    p = tmp_path / "bad.txt"
    p.write_text(TUM_OK.replace("2.0 1 0 0 0 0 0 1", line3))
    with pytest.raises(DataFormatError) as e:
        read_tum(p)
    assert (e.value.line, e.value.field) == (4, field)
    assert words in str(e.value) and "bad.txt" in str(e.value) and "line 4" in str(e.value)


def test_tum_normalizes_small_norm_error(tmp_path):
    p = tmp_path / "q.txt"
    p.write_text("1.0 0 0 0 0 0 0 1.0005\n")
    np.testing.assert_allclose(read_tum(p).quats_xyzw, [[0, 0, 0, 1]])


def test_tum_empty_and_binary(tmp_path):
    p = tmp_path / "e.txt"
    p.write_text("# nothing\n")
    with pytest.raises(DataFormatError, match="no poses"):
        read_tum(p)
    p.write_bytes(b"1.0 0 0 0 0 0 0 1\n2.0 0 0 \xff 0 0 0 1\n")
    with pytest.raises(DataFormatError) as e:
        read_tum(p)
    assert e.value.line == 2


def test_euroc_malformed(tmp_path):
    p = tmp_path / "d.csv"
    good = "#h\n1000000000,0,0,0,1,0,0,0\n2000000000,0,0,0,1,0,0,0\n"
    for text, line, field in [
        (good.replace("2000000000,0,0,0,1,0,0,0", "2000000000,0,0,0,1,0,0"), 3, "q_RS_z"),
        (good.replace("2000000000", "2.5e9"), 3, "#timestamp [ns]"),
        (good.replace("2000000000", "500"), 3, "#timestamp [ns]"),
        (good.replace("2000000000,0,0,0,1", "2000000000,0,0,0,2"), 3, "q_RS_w q_RS_x q_RS_y q_RS_z"),
        (good.replace("1000000000,0,0", "1000000000,x,0"), 2, "p_RS_R_x"),
    ]:
        p.write_text(text)
        with pytest.raises(DataFormatError) as e:
            read_euroc_csv(p)
        assert (e.value.line, e.value.field) == (line, field), str(e.value)


def test_kitti_malformed(tmp_path):
    p = tmp_path / "00.txt"
    eye = "1 0 0 0 0 1 0 0 0 0 1 0"
    p.write_text(f"{eye}\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(DataFormatError) as e:
        read_kitti_poses(p)
    assert (e.value.line, e.value.field) == (2, "t2")
    p.write_text(f"{eye}\n1 0 0 0 0 2 0 0 0 0 1 0\n")
    with pytest.raises(DataFormatError, match="not a rotation") as e:
        read_kitti_poses(p)
    assert e.value.line == 2
    p.write_text(f"{eye}\n{eye}\n")
    (tmp_path / "t.txt").write_text("0.0\n0.0\n")
    with pytest.raises(DataFormatError) as e:
        read_kitti_poses(p, times_path=tmp_path / "t.txt")
    assert (e.value.line, e.value.field) == (2, "timestamp") and "t.txt" in str(e.value)
