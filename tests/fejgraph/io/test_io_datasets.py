"""Loaders of the data sets in the gtsam wheel (EuRoC V1_01 eqvio CSV, KITTI 00 stereo VO) and a fuzz test of all readers."""
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fejgraph import data
from fejgraph.errors import DataFormatError
from fejgraph.io import (
    eqvio_example_path,
    kitti_vo_example_paths,
    read_euroc_csv,
    read_eqvio_csv,
    read_kitti_poses,
    read_kitti_vo,
    read_tum,
)

EUROC_GT = data.path("euroc-v1_01-gt")
# EuRoC cam0 sensor.yaml T_BS (camera to body)
T_BS_CAM0 = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0],
])  # fmt: skip


@pytest.fixture(scope="module")
def eqvio():
    return read_eqvio_csv()


def test_eqvio_full_file(eqvio):
    d = eqvio
    assert len(d.imu) == 6001 and d.imu.gyro.shape == d.imu.acc.shape == (6001, 3)
    assert np.all(np.diff(d.imu.t) > 0) and d.imu.t[-1] - d.imu.t[0] == pytest.approx(30.0, abs=1e-6)
    assert len(d.frames) == 601 and sum(len(f.ids) for f in d.frames) == 13316
    assert np.all(np.diff([f.t for f in d.frames]) > 0)
    assert [f.frame_idx for f in d.frames] == list(range(601))
    f0 = d.frames[0]
    assert f0.t == d.t0 == d.imu.t[0] and len(f0.ids) == 12 and f0.uv.shape == (12, 2)
    np.testing.assert_allclose(f0.uv[0], [0.24214458769801039, 0.29022359629266958])
    # at rest at the start: |acc| ~ g, small gyro
    assert np.linalg.norm(d.imu.acc[:200].mean(0)) == pytest.approx(9.81, abs=0.1)
    assert np.abs(d.imu.gyro[:200].mean(0)).max() < 0.1
    assert (d.intrinsics.fx, d.intrinsics.cy) == (458.654, 248.375)
    np.testing.assert_allclose(d.T_imu_cam, T_BS_CAM0, atol=1e-9)
    assert len(d.eqf_params) == 35 and d.eqf_params["eqf.coordinate_choice"] == "InvDepth"
    assert d.eqf_params["eqf.measurement_noise_variance_norm"] == pytest.approx(1.7755656006412381e-05)
    assert read_tum(EUROC_GT).stamps[0] == pytest.approx(d.t0, abs=1e-4)


def test_eqvio_slice_stops_reading_at_its_end(monkeypatch):
    """A 1 s slice of the 30 s file splits only the rows up to the first one past its end."""
    import fejgraph.io.eqvio_csv as eqvio_csv

    split, rows = eqvio_csv.split_fields, []
    monkeypatch.setattr(eqvio_csv, "split_fields", lambda s, sep: rows.append(s) or split(s, sep))
    d = read_eqvio_csv(max_duration=1.0)
    assert len(d.imu) == 201 and len(d.frames) == 21 and d.imu.t[-1] - d.t0 <= 1.0
    n_file = len(Path(eqvio_example_path()).read_text().splitlines())
    n_slice = len(d.imu) + sum(len(f.ids) for f in d.frames)
    meta = sum(r.startswith("meta") for r in rows)
    assert len(rows) == 1 + meta + n_slice + 1 < n_file / 10     # header, meta rows, the slice, the row past it


def _corrupt_line(src: Path, dst: Path, lineno: int, fn) -> str:
    lines = src.read_text().split("\n")
    lines[lineno - 1] = fn(lines[lineno - 1])
    dst.write_text("\n".join(lines))
    return lines[lineno - 1]


def test_eqvio_malformed_copies(tmp_path):
    src, dst = Path(eqvio_example_path()), tmp_path / "eqvio.csv"
    _corrupt_line(src, dst, 100, lambda s: ",".join(s.split(",")[:8]))  # truncated line
    with pytest.raises(DataFormatError) as e:
        read_eqvio_csv(dst)
    assert e.value.line == 100 and e.value.field == "gz" and "eqvio.csv" in str(e.value)
    line = _corrupt_line(src, dst, 5000, lambda s: s.replace(s.split(",")[1], "12:00", 1))  # non-numeric stamp
    assert line.startswith(("imu", "vision_feature"))
    with pytest.raises(DataFormatError) as e:
        read_eqvio_csv(dst)
    assert (e.value.line, e.value.field) == (5000, "t_abs")
    _corrupt_line(src, dst, 41, lambda s: s.replace("458.654", "4x8"))  # camera_fx
    with pytest.raises(DataFormatError) as e:
        read_eqvio_csv(dst)
    assert (e.value.line, e.value.field) == (41, "camera_fx")


def test_kitti_vo_files():
    d = read_kitti_vo()
    c = d.calibration
    assert (c.fx, c.fy, c.skew, c.cx, c.cy) == (718.856, 718.856, 0.0, 607.1928, 185.2157)
    assert c.baseline == pytest.approx(0.5371657189)
    assert len(d.poses) == 135 and min(d.poses) == 0 and max(d.poses) == 153
    np.testing.assert_allclose(d.poses[0], np.eye(4))
    assert d.poses[1][2, 3] == pytest.approx(0.676456)  # moving along the camera's z axis
    fac = d.factors
    assert len(fac) == 88781 and fac.p_cam.shape == (88781, 3)
    assert len(np.unique(fac.landmark_id)) == 26136 and np.all(fac.uL >= fac.uR)
    assert set(np.unique(fac.pose_id)) <= set(d.poses)
    # disparity matches depth: uL - uR = fx b / Z (the file's triangulation)
    np.testing.assert_allclose(fac.uL - fac.uR, c.fx * c.baseline / fac.p_cam[:, 2], rtol=1e-3, atol=1e-2)
    L = fac.initial_landmarks(d.poses)
    assert len(L) == 26136 and np.allclose(L[7], [-6.64609, -4.05136, 16.7814])
    assert d.calibration.to_gtsam().baseline() == pytest.approx(c.baseline)


def test_kitti_vo_slice_parses_only_its_rows(monkeypatch):
    """``max_pose`` filters rows by their first field; only the kept rows are parsed as numbers."""
    import fejgraph.io.kitti_vo as kitti_vo

    table, parsed = kitti_vo.numeric_table, []
    monkeypatch.setattr(kitti_vo, "numeric_table", lambda path, lines, *a, **k: parsed.append(len(lines))
                        or table(path, lines, *a, **k))
    d = read_kitti_vo(max_pose=5)
    assert sorted(d.poses) == list(range(6)) and d.factors.pose_id.max() == 5 and len(d.factors) > 1000
    assert len(d.factors) in parsed and sum(parsed) < 88781 / 10


def test_kitti_vo_malformed_copies(tmp_path):
    cal, poses, factors = map(Path, kitti_vo_example_paths())
    dst = tmp_path / "f.txt"
    _corrupt_line(factors, dst, 5000, lambda s: " ".join(s.split()[:5]))
    with pytest.raises(DataFormatError) as e:
        read_kitti_vo(cal, poses, dst)
    assert (e.value.line, e.value.field) == (5000, "X") and "f.txt" in str(e.value)
    _corrupt_line(factors, dst, 70000, lambda s: s.replace(s.split()[3], "abc", 1))
    with pytest.raises(DataFormatError) as e:
        read_kitti_vo(cal, poses, dst)
    assert e.value.line == 70000 and e.value.field in ("uL", "uR")
    _corrupt_line(factors, dst, 7, lambda s: "9999 " + s.split(maxsplit=1)[1])
    with pytest.raises(DataFormatError, match="no entry") as e:
        read_kitti_vo(cal, poses, dst)
    assert e.value.line == 7
    _corrupt_line(poses, dst, 3, lambda s: s.replace(s.split()[5], "nan", 1))
    with pytest.raises(DataFormatError) as e:
        read_kitti_vo(cal, dst, factors)
    assert e.value.line == 3 and e.value.field.startswith("T")
    dst.write_text("718.856 718.856 0.0 607.1928 185.2157")
    with pytest.raises(DataFormatError) as e:
        read_kitti_vo(dst, poses, factors)
    assert (e.value.line, e.value.field) == (1, "baseline")


# ---------------------------------------------------------------- fuzz
def _head(path, n: int) -> bytes:
    return ("\n".join(Path(path).read_text().split("\n")[:n]) + "\n").encode()


TOKENS = [b"nan", b"inf", b"-1", b"1e400", b"", b",", b" ", b"x", b"99999999999999999999999", b"0", b"\n", b"#"]
MUTATION = st.one_of(
    st.tuples(st.just("set"), st.integers(0, 2**20), st.integers(0, 255)),
    st.tuples(st.just("delete"), st.integers(0, 2**20), st.integers(1, 40)),
    st.tuples(st.just("insert"), st.integers(0, 2**20), st.binary(min_size=1, max_size=6)),
    st.tuples(st.just("token"), st.integers(0, 2**20), st.sampled_from(TOKENS)),
    st.tuples(st.just("dropline"), st.integers(0, 2**20)),
    st.tuples(st.just("dupline"), st.integers(0, 2**20)),
    st.tuples(st.just("swaplines"), st.integers(0, 2**20), st.integers(0, 2**20)),
)
FUZZ = settings(max_examples=1000, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])  # fmt: skip


def mutate(data: bytes, ops) -> bytes:
    for op in ops:
        if not data:
            data = b"\x00"
        kind, pos = op[0], op[1] % len(data)
        if kind == "set":
            data = data[:pos] + bytes([op[2]]) + data[pos + 1 :]
        elif kind == "delete":
            data = data[:pos] + data[pos + op[2] :]
        elif kind == "insert":
            data = data[:pos] + op[2] + data[pos:]
        elif kind == "token":  # replace the field starting at pos
            end = pos
            while end < len(data) and data[end : end + 1] not in (b" ", b",", b"\n"):
                end += 1
            data = data[:pos] + op[2] + data[end:]
        else:
            lines = data.split(b"\n")
            i = pos % len(lines)
            if kind == "dropline":
                del lines[i]
            elif kind == "dupline":
                lines.insert(i, lines[i])
            else:
                j = op[2] % len(lines)
                lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
    return data


def _expect_typed(fn, *args):
    try:
        return fn(*args)
    except DataFormatError as e:
        assert e.line is None or e.line >= 1
        return None


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    cal, poses, factors = kitti_vo_example_paths()
    tum = b"# timestamp tx ty tz qx qy qz qw\n" + b"".join(
        f"{1.0 + 0.05 * i:.6f} {i * 0.1:.6f} 0.2 -0.3 0.0 0.0 {np.sin(0.01 * i):.9f} {np.cos(0.01 * i):.9f}\n".encode()
        for i in range(6)
    )
    return {
        "dir": d,
        "tum": tum,
        "euroc": b"#timestamp [ns],x,y,z,qw,qx,qy,qz\n1000000000,0,0,0,1,0,0,0\n1050000000,0.1,0,0,0.6,0.8,0,0\n",
        "kitti": b"1 0 0 0 0 1 0 0 0 0 1 0\n0 -1 0 1 1 0 0 2 0 0 1 3\n",
        "eqvio": _head(eqvio_example_path(), 53 + 30),
        "kitti_vo": (Path(cal).read_bytes(), _head(poses, 4), _head(factors, 40)),
    }


def _check_traj(tr):
    if tr is not None:
        assert len(tr) > 0 and np.all(np.diff(tr.stamps) > 0) and np.isfinite(tr.positions).all()
        np.testing.assert_allclose(np.linalg.norm(tr.quats_xyzw, axis=1), 1.0, atol=1e-12)


@FUZZ
@given(ops=st.lists(MUTATION, min_size=1, max_size=4))
def test_fuzz_trajectory_readers(seeds, ops):
    for name, reader in (("tum", read_tum), ("euroc", read_euroc_csv), ("kitti", read_kitti_poses)):
        p = seeds["dir"] / f"traj_{name}.txt"
        p.write_bytes(mutate(seeds[name], ops))
        _check_traj(_expect_typed(reader, p))


@FUZZ
@given(ops=st.lists(MUTATION, min_size=1, max_size=4))
def test_fuzz_eqvio(seeds, ops):
    p = seeds["dir"] / "eqvio.csv"
    p.write_bytes(mutate(seeds["eqvio"], ops))
    d = _expect_typed(read_eqvio_csv, p)
    if d is not None:
        assert np.all(np.diff(d.imu.t) > 0) and np.isfinite(d.imu.gyro).all() and np.isfinite(d.imu.acc).all()
        assert all(np.isfinite(f.uv).all() and len(set(f.ids.tolist())) == len(f.ids) for f in d.frames)
        assert np.allclose(d.T_imu_cam[:3, :3] @ d.T_imu_cam[:3, :3].T, np.eye(3))


@FUZZ
@given(which=st.integers(0, 2), ops=st.lists(MUTATION, min_size=1, max_size=4))
def test_fuzz_kitti_vo(seeds, which, ops):
    paths = [seeds["dir"] / f"kvo_{k}.txt" for k in ("cal", "poses", "factors")]
    for k, (p, data) in enumerate(zip(paths, seeds["kitti_vo"])):
        p.write_bytes(mutate(data, ops) if k == which else data)
    d = _expect_typed(read_kitti_vo, *paths)
    if d is not None:
        assert np.isfinite(d.factors.p_cam).all() and (d.factors.p_cam[:, 2] > 0).all()
        assert all(np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3)) for T in d.poses.values())
