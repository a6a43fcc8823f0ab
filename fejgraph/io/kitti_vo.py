"""Loaders of the KITTI 00 stereo VO files shipped in the gtsam wheel (as GTSAM's ``StereoVOExample_large`` reads them).

Layouts (whitespace-separated):

- ``VO_calibration00.txt``: ``fx fy skew cx cy baseline`` (px, px, -, px, px, m);
- ``VO_camera_poses00.txt``: per line ``pose_id`` then the 16 entries of
  ``T_world_cam`` row-major (4x4); ids need not be contiguous (00 skips some);
- ``VO_stereo_factors00.txt``: per line ``pose_id landmark_id uL uR v X Y Z``:
  a rectified stereo measurement (left/right column, common row, px) and the
  landmark triangulated in *that* camera's frame ``p_cam``; the example
  initializes a landmark from its first row as ``p_world = T_world_cam p_cam``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fejgraph.errors import DataFormatError
from fejgraph.io._parse import data_lines, numeric_table, parse_int, project_rotations, read_text, split_fields

CALIBRATION_FIELDS = ("fx", "fy", "skew", "cx", "cy", "baseline")
POSE_FIELDS = ("pose_id",) + tuple(f"T{i}{j}" for i in range(4) for j in range(4))
FACTOR_FIELDS = ("pose_id", "landmark_id", "uL", "uR", "v", "X", "Y", "Z")


def kitti_vo_example_paths(sequence: str = "00") -> tuple[str, str, str]:
    """Paths of ``VO_calibration``, ``VO_camera_poses``, ``VO_stereo_factors`` for ``sequence`` in the gtsam wheel."""
    import gtsam

    return tuple(gtsam.findExampleDataFile(f"VO_{n}{sequence}.txt") for n in ("calibration", "camera_poses", "stereo_factors"))


@dataclass(frozen=True)
class StereoCalibration:
    """Rectified stereo pinhole: ``uL = fx X/Z + skew Y/Z + cx``, ``v = fy Y/Z + cy``, ``uR = uL - fx b / Z``."""

    fx: float
    fy: float
    skew: float
    cx: float
    cy: float
    baseline: float

    def to_gtsam(self):
        """As ``gtsam.Cal3_S2Stereo``."""
        import gtsam

        return gtsam.Cal3_S2Stereo(self.fx, self.fy, self.skew, self.cx, self.cy, self.baseline)


@dataclass(frozen=True)
class StereoObservations:
    """Stereo factor records, one per row: ``pose_id, landmark_id (n,)``, ``uL, uR, v (n,)``, ``p_cam (n,3)``.

    ``line (n,)`` is each record's line number in its file.
    """

    pose_id: np.ndarray
    landmark_id: np.ndarray
    uL: np.ndarray
    uR: np.ndarray
    v: np.ndarray
    p_cam: np.ndarray
    line: np.ndarray

    def __len__(self) -> int:
        return len(self.pose_id)

    def first_observations(self) -> np.ndarray:
        """Row index of each landmark's first record, ordered by landmark id."""
        _, first = np.unique(self.landmark_id, return_index=True)
        return first

    def initial_landmarks(self, poses: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """``p_world = T_world_cam[pose] p_cam`` from each landmark's first record (GTSAM's initialization)."""
        out = {}
        for r in self.first_observations():
            T = poses[int(self.pose_id[r])]
            out[int(self.landmark_id[r])] = T[:3, :3] @ self.p_cam[r] + T[:3, 3]
        return out


def read_kitti_vo_calibration(path) -> StereoCalibration:
    """Read ``fx fy skew cx cy baseline``; focal lengths and baseline must be positive."""
    lines = data_lines(path, read_text(path))
    if len(lines) != 1:
        raise DataFormatError(path, lines[1][0] if lines else None, None, f"expected one line, found {len(lines)}")
    v, ln = numeric_table(path, lines, CALIBRATION_FIELDS, exact=True)
    cal = StereoCalibration(*map(float, v[0]))
    for name in ("fx", "fy", "baseline"):
        if getattr(cal, name) <= 0:
            raise DataFormatError(path, int(ln[0]), name, f"must be positive, got {getattr(cal, name)!r}")
    return cal


def read_kitti_vo_poses(path) -> dict[int, np.ndarray]:
    """Read ``pose_id`` + 16 row-major entries per line into ``{pose_id: T_world_cam (4,4)}``.

    The last row must be ``[0 0 0 1]`` (to 1e-9); rotations within 1e-3 of
    orthonormal are projected onto SO(3), others raise; ids are unique.
    """
    lines = data_lines(path, read_text(path))
    v, ln = numeric_table(path, lines, POSE_FIELDS, exact=True)
    if not len(v):
        raise DataFormatError(path, None, None, "no poses in file")
    ids = [parse_int(path, n, "pose_id", split_fields(s, None)[0]) for n, s in lines]
    T = v[:, 1:].reshape(-1, 4, 4).copy()
    bad = np.flatnonzero(np.abs(T[:, 3, :] - [0, 0, 0, 1]).max(axis=1) > 1e-9)
    if bad.size:
        raise DataFormatError(path, int(ln[bad[0]]), "T30..T33", "last row is not [0 0 0 1]")
    T[:, :3, :3] = project_rotations(path, T[:, :3, :3], ln, "T00..T22")
    out: dict[int, np.ndarray] = {}
    for k, n, Ti in zip(ids, ln, T):
        if k in out:
            raise DataFormatError(path, int(n), "pose_id", f"pose {k} repeated")
        out[k] = Ti
    return out


def read_kitti_vo_factors(path, max_pose: int | None = None) -> StereoObservations:
    """Read ``pose_id landmark_id uL uR v X Y Z`` rows (optionally only rows with ``pose_id <= max_pose``).

    Ids are non-negative integers; pixel fields and ``p_cam`` are finite; ``Z > 0``.
    """
    lines = data_lines(path, read_text(path))
    if max_pose is not None:
        keep = []
        for n, s in lines:
            tok = split_fields(s, None)[0]
            if parse_int(path, n, "pose_id", tok) <= max_pose:
                keep.append((n, s))
        lines = keep
    v, ln = numeric_table(path, lines, FACTOR_FIELDS, exact=True)
    if not len(v):
        raise DataFormatError(path, None, None, "no stereo factor rows")
    ids = np.empty((len(v), 2), dtype=np.int64)
    for r, (n, s) in enumerate(lines):
        f = split_fields(s, None)
        ids[r] = parse_int(path, n, "pose_id", f[0]), parse_int(path, n, "landmark_id", f[1])
    bad = np.flatnonzero(v[:, 7] <= 0)
    if bad.size:
        raise DataFormatError(path, int(ln[bad[0]]), "Z", f"non-positive depth {v[bad[0], 7]!r}")
    return StereoObservations(ids[:, 0], ids[:, 1], v[:, 2].copy(), v[:, 3].copy(), v[:, 4].copy(), v[:, 5:8].copy(), ln)


@dataclass(frozen=True)
class KittiVoData:
    """The three KITTI VO files together."""

    calibration: StereoCalibration
    poses: dict[int, np.ndarray]
    factors: StereoObservations


def read_kitti_vo(calibration_path=None, poses_path=None, factors_path=None, max_pose: int | None = None) -> KittiVoData:
    """Read the three files (defaults: the wheel's sequence 00); ``max_pose`` keeps poses and factors ``<= max_pose``.

    Every factor's pose id must have a pose.
    """
    dc, dp, df = kitti_vo_example_paths() if None in (calibration_path, poses_path, factors_path) else (None,) * 3
    cp, pp, fp = calibration_path or dc, poses_path or dp, factors_path or df
    cal = read_kitti_vo_calibration(cp)
    poses = read_kitti_vo_poses(pp)
    if max_pose is not None:
        poses = {k: T for k, T in poses.items() if k <= max_pose}
    fac = read_kitti_vo_factors(fp, max_pose=max_pose)
    missing = np.setdiff1d(np.unique(fac.pose_id), np.fromiter(poses, dtype=np.int64, count=len(poses)))
    if missing.size:
        row = int(np.flatnonzero(fac.pose_id == missing[0])[0])
        raise DataFormatError(fp, int(fac.line[row]), "pose_id", f"pose {missing[0]} has no entry in {pp}")
    return KittiVoData(cal, poses, fac)
