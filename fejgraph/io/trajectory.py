"""Trajectories of body poses ``T_world_body`` and their TUM, EuRoC CSV and KITTI file layouts.

Conventions: positions ``p_world_body`` in metres, Hamilton quaternions
``q_world_body`` stored ``[qx, qy, qz, qw]`` (scalar last, as TUM and scipy),
stamps in seconds. Readers validate every line (missing column, non-numeric or
non-finite field, quaternion norm off by more than 1e-3, non-increasing stamps)
and raise :class:`~fejgraph.errors.DataFormatError` naming file, line and field;
quaternions within the tolerance are normalized. Then the poses must be physically plausible
(:mod:`fejgraph.io.plausibility`: time unit, gaps, speed, acceleration), unless the reader is
given ``plausibility=None``.
"""
from __future__ import annotations

from dataclasses import dataclass
from decimal import Decimal
from fractions import Fraction

import numpy as np
from scipy.spatial.transform import Rotation

from fejgraph.errors import DataFormatError
from fejgraph.io._parse import (
    check_increasing,
    data_lines,
    normalize_quaternions,
    numeric_table,
    parse_int,
    project_rotations,
    read_text,
    split_fields,
)
from fejgraph.io.plausibility import PLAUSIBLE, Plausibility, check_plausible
from fejgraph.io.results import write_text

TUM_FIELDS = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
EUROC_FIELDS = ("#timestamp [ns]", "p_RS_R_x", "p_RS_R_y", "p_RS_R_z", "q_RS_w", "q_RS_x", "q_RS_y", "q_RS_z")
KITTI_FIELDS = tuple(f"r{i}{j}" if j < 3 else f"t{i}" for i in range(3) for j in range(4))


@dataclass
class Trajectory:
    """Stamped poses ``T_world_body``: ``stamps (n,)`` s, ``positions (n,3)`` m, ``quats_xyzw (n,4)``."""

    stamps: np.ndarray
    positions: np.ndarray
    quats_xyzw: np.ndarray

    def __post_init__(self):
        self.stamps = np.asarray(self.stamps, dtype=float).reshape(-1)
        self.positions = np.asarray(self.positions, dtype=float).reshape(-1, 3)
        self.quats_xyzw = np.asarray(self.quats_xyzw, dtype=float).reshape(-1, 4)
        n = len(self.stamps)
        if len(self.positions) != n or len(self.quats_xyzw) != n:
            raise ValueError(
                f"Trajectory: {n} stamps, {len(self.positions)} positions, {len(self.quats_xyzw)} quaternions"
            )

    def __len__(self) -> int:
        return len(self.stamps)

    def rotations(self) -> np.ndarray:
        """``R_world_body`` as (n,3,3)."""
        if not len(self):
            return np.zeros((0, 3, 3))
        return Rotation.from_quat(self.quats_xyzw).as_matrix()

    def poses(self) -> np.ndarray:
        """``T_world_body`` as (n,4,4) homogeneous matrices."""
        T = np.tile(np.eye(4), (len(self), 1, 1))
        T[:, :3, :3] = self.rotations()
        T[:, :3, 3] = self.positions
        return T

    @classmethod
    def from_poses(cls, stamps, poses) -> "Trajectory":
        """From (n,4,4) matrices ``T_world_body``; rotations must be orthonormal (scipy projects them)."""
        T = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        q = Rotation.from_matrix(T[:, :3, :3]).as_quat() if len(T) else np.zeros((0, 4))
        return cls(stamps, T[:, :3, 3].copy(), q)

    def slice(self, start: int = 0, stop: int | None = None) -> "Trajectory":
        """Poses ``start:stop`` as a new trajectory."""
        s = slice(start, stop)
        return Trajectory(self.stamps[s].copy(), self.positions[s].copy(), self.quats_xyzw[s].copy())


def _check_not_empty(path, n: int) -> None:
    if n == 0:
        raise DataFormatError(path, None, None, "no poses in file")


# ---------------------------------------------------------------- TUM
def read_tum(path, plausibility: Plausibility | None = PLAUSIBLE) -> Trajectory:
    """Read ``timestamp tx ty tz qx qy qz qw`` lines; '#' comments, blank lines and extra columns skipped.

    ``plausibility``: the limits of :func:`fejgraph.io.plausibility.check_plausible` (time unit,
    gaps, speed, acceleration), None to skip them."""
    lines = data_lines(path, read_text(path))
    v, ln = numeric_table(path, lines, TUM_FIELDS)
    _check_not_empty(path, len(v))
    check_increasing(path, v[:, 0], ln, "timestamp")
    q = normalize_quaternions(path, v[:, 4:8], ln, "qx qy qz qw")
    if plausibility is not None:
        check_plausible(path, v[:, 0], v[:, 1:4], ln, plausibility)
    return Trajectory(v[:, 0], v[:, 1:4], q)


def write_tum(path, traj: Trajectory) -> None:
    """Write TUM lines with shortest round-trip float formatting."""
    lines = ["# " + " ".join(TUM_FIELDS)]
    lines += [" ".join(repr(float(x)) for x in (t, *p, *q)) for t, p, q in zip(traj.stamps, traj.positions, traj.quats_xyzw)]
    write_text(path, "\n".join(lines) + "\n")


# ---------------------------------------------------------------- EuRoC CSV
def _ns_to_s(ns: int) -> float:
    """Nanoseconds to the float nearest ``ns / 1e9`` (no loss from ``ns`` exceeding 2^53)."""
    return float(Fraction(ns, 10**9))


def _s_to_ns(t: float) -> int:
    """Seconds to the nearest integer nanosecond, exactly: ``round(Decimal(t) * 1e9)``."""
    return int((Decimal(float(t)) * 10**9).to_integral_value())


def read_euroc_csv(path, plausibility: Plausibility | None = PLAUSIBLE) -> Trajectory:
    """Read EuRoC ``state_groundtruth_estimate0/data.csv``: ``t[ns], p_RS_R (3), q_RS (w, x, y, z), ...``.

    Stamps must be integer nanoseconds (``t = ns / 1e9``); columns after the
    quaternion (velocity, biases) are ignored. ``plausibility``: as :func:`read_tum`'s.
    """
    lines = data_lines(path, read_text(path))
    v, ln = numeric_table(path, lines, EUROC_FIELDS, delimiter=",")
    _check_not_empty(path, len(v))
    stamps = np.array(
        [_ns_to_s(parse_int(path, n, EUROC_FIELDS[0], split_fields(s, ",")[0])) for n, s in lines]
    )
    check_increasing(path, stamps, ln, EUROC_FIELDS[0])
    q_wxyz = normalize_quaternions(path, v[:, 4:8], ln, "q_RS_w q_RS_x q_RS_y q_RS_z")
    if plausibility is not None:
        check_plausible(path, stamps, v[:, 1:4], ln, plausibility, (EUROC_FIELDS[0], "p_RS_R_x p_RS_R_y p_RS_R_z"))
    return Trajectory(stamps, v[:, 1:4], q_wxyz[:, [1, 2, 3, 0]])


def write_euroc_csv(path, traj: Trajectory) -> None:
    """Write the EuRoC ground-truth CSV layout (first eight columns; stamps in integer ns)."""
    header = "#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []"
    lines = [header] + [",".join([str(_s_to_ns(t))] + [repr(float(x)) for x in (*p, q[3], q[0], q[1], q[2])])
                        for t, p, q in zip(traj.stamps, traj.positions, traj.quats_xyzw)]
    write_text(path, "\n".join(lines) + "\n")


# ---------------------------------------------------------------- KITTI
def read_kitti_poses(path, times_path=None, plausibility: Plausibility | None = PLAUSIBLE) -> Trajectory:
    """Read KITTI odometry poses: 12 numbers per line, ``[R | t]`` row-major (3x4).

    Stamps are the line index ``0, 1, ...`` or, with ``times_path``, one stamp
    per line of that file (KITTI ``times.txt``). Rotations with
    ``max|R^T R - I| <= 1e-3`` are projected onto SO(3) (SVD), others raise.
    ``plausibility``: as :func:`read_tum`'s, with ``times_path`` only (index stamps say no time).
    """
    lines = data_lines(path, read_text(path), comment="#")
    v, ln = numeric_table(path, lines, KITTI_FIELDS, exact=True)
    _check_not_empty(path, len(v))
    M = v.reshape(-1, 3, 4)
    R = project_rotations(path, M[:, :, :3], ln, "r00..r22")
    if times_path is None:
        stamps = np.arange(len(v), dtype=float)
    else:
        tl = data_lines(times_path, read_text(times_path))
        tv, tln = numeric_table(times_path, tl, ("timestamp",), exact=True)
        if len(tv) != len(v):
            raise DataFormatError(times_path, None, "timestamp", f"{len(tv)} stamps for {len(v)} poses in {path}")
        stamps = tv[:, 0]
        check_increasing(times_path, stamps, tln, "timestamp")
        if plausibility is not None:
            check_plausible(path, stamps, M[:, :, 3], ln, plausibility, ("timestamp (times file)", "t0 t1 t2"))
    q = Rotation.from_matrix(R).as_quat()
    return Trajectory(stamps, M[:, :, 3].copy(), q)


def write_kitti_poses(path, traj: Trajectory, times_path=None) -> None:
    """Write KITTI poses (12 numbers per line) and, with ``times_path``, the stamps one per line."""
    T = traj.poses()
    write_text(path, "".join(" ".join(repr(float(x)) for x in Ti[:3, :].reshape(-1)) + "\n" for Ti in T))
    if times_path is not None:
        write_text(times_path, "".join(repr(float(t)) + "\n" for t in traj.stamps))
