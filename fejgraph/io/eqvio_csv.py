"""Loader of GTSAM's EuRoC V1_01_easy replay extract ``eqvio_processed_30s.csv``.

Layout (one header line, then comma-separated rows of 22 columns)::

    row_type,t_abs,t_rel,seq,frame_idx,landmark_id,gx,gy,gz,ax,ay,az,
    bgx,bgy,bgz,bax,bay,baz,u_norm,v_norm,key,value

- ``meta`` rows: only ``key, value`` (``format_version``, ``measurement_space``
  = ``normalized``, ``t0_abs``, ``duration_sec``, ``eqf.*`` filter parameters,
  ``camera_fx/fy/cx/cy`` and the extrinsic ``T_ci_tx/ty/tz/qw/qx/qy/qz``);
- ``imu`` rows: ``t_abs, t_rel, seq``, gyro ``gx gy gz`` [rad/s], accelerometer
  ``ax ay az`` [m/s^2] and bias velocities ``bgx..baz`` (all zero here);
- ``vision_feature`` rows: ``t_abs, t_rel, seq, frame_idx, landmark_id,
  u_norm, v_norm``: normalized image coordinates ``(x/z, y/z)`` of a tracked
  feature; consecutive rows with one ``seq`` form one frame (as GTSAM's
  ``EqVIOReplayHelper.h`` groups them).

``T_ci`` is the pose of the camera in the IMU frame, ``p_imu = T_ci p_cam``
(its translation equals EuRoC's cam0 ``T_BS``), here ``T_imu_cam``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fejgraph.errors import DataFormatError
from fejgraph.io._parse import parse_float, parse_int, read_text, split_fields

COLUMNS = (
    "row_type", "t_abs", "t_rel", "seq", "frame_idx", "landmark_id", "gx", "gy", "gz", "ax", "ay", "az",
    "bgx", "bgy", "bgz", "bax", "bay", "baz", "u_norm", "v_norm", "key", "value",
)  # fmt: skip
_IMU_FIELDS = ("gx", "gy", "gz", "ax", "ay", "az", "bgx", "bgy", "bgz", "bax", "bay", "baz")
_EXTRINSIC_KEYS = ("T_ci_tx", "T_ci_ty", "T_ci_tz", "T_ci_qw", "T_ci_qx", "T_ci_qy", "T_ci_qz")
_INTRINSIC_KEYS = ("camera_fx", "camera_fy", "camera_cx", "camera_cy")


def eqvio_example_path() -> str:
    """Path of ``eqvio_processed_30s.csv`` in the installed gtsam wheel."""
    import gtsam

    return gtsam.findExampleDataFile("eqvio_processed_30s.csv")


@dataclass(frozen=True)
class ImuSamples:
    """IMU rows: ``t (n,)`` s, ``gyro (n,3)`` rad/s, ``acc (n,3)`` m/s^2, bias velocities ``(n,3)``."""

    t: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    gyro_bias_vel: np.ndarray
    acc_bias_vel: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class FeatureFrame:
    """One camera frame: feature ``ids (m,)`` and normalized coordinates ``uv (m,2) = (x/z, y/z)``."""

    t: float
    frame_idx: int
    ids: np.ndarray
    uv: np.ndarray


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Pixel intrinsics of the camera the normalized coordinates came from: ``u = fx x + cx``, ``v = fy y + cy``."""

    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class EqvioDataset:
    """Contents of the replay CSV; ``eqf_params`` maps each ``eqf.*`` key to a float (or its string)."""

    path: str
    imu: ImuSamples
    frames: list[FeatureFrame]
    intrinsics: PinholeIntrinsics
    T_imu_cam: np.ndarray
    t0: float
    eqf_params: dict[str, float | str] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)


def _meta_value(value: str) -> float | str:
    try:
        return float(value)
    except ValueError:
        return value


def read_eqvio_csv(path=None, max_duration: float | None = None) -> EqvioDataset:
    """Read the replay CSV (default: the wheel's file), optionally only rows with ``t_abs - t0 <= max_duration``.

    Every IMU and feature field must be present, numeric and finite; IMU and
    frame stamps strictly increase; ids are non-negative and unique per frame;
    ``T_ci`` must have a unit quaternion (to 1e-3; normalized).
    """
    path = eqvio_example_path() if path is None else str(path)
    lines = read_text(path).split("\n")
    header = split_fields(lines[0], ",")
    col = {name: i for i, name in enumerate(header)}
    for name in COLUMNS:
        if name not in col:
            raise DataFormatError(path, 1, name, "missing column in header")
    ncol = len(header)
    i_t, i_seq, i_fr, i_lm, i_u, i_v = (col[c] for c in ("t_abs", "seq", "frame_idx", "landmark_id", "u_norm", "v_norm"))
    i_imu = [col[c] for c in _IMU_FIELDS]

    meta: dict[str, str] = {}
    meta_line: dict[str, int] = {}
    imu_t, imu_v = [], []
    frames: list[FeatureFrame] = []
    cur: dict | None = None  # frame being collected
    t_end = None

    def close_frame():
        if cur is not None:
            frames.append(FeatureFrame(cur["t"], cur["frame_idx"], np.array(cur["ids"], dtype=np.int64),
                                       np.array(cur["uv"], dtype=float).reshape(-1, 2)))  # fmt: skip

    for lineno, raw in enumerate(lines[1:], start=2):
        s = raw.strip()
        if not s:
            continue
        f = split_fields(s, ",")
        if len(f) != ncol:
            what = header[len(f)] if len(f) < ncol else None
            raise DataFormatError(path, lineno, what, f"expected {ncol} fields, found {len(f)}")
        kind = f[col["row_type"]]
        if kind == "meta":
            key = f[col["key"]]
            if not key:
                raise DataFormatError(path, lineno, "key", "meta row without key")
            meta[key], meta_line[key] = f[col["value"]], lineno
            continue
        if kind not in ("imu", "vision_feature"):
            raise DataFormatError(path, lineno, "row_type", f"unknown row type {kind[:40]!r}")
        t = parse_float(path, lineno, "t_abs", f[i_t])
        if t_end is None:
            t0 = parse_float(path, meta_line.get("t0_abs", lineno), "t0_abs", meta.get("t0_abs", f[i_t]))
            t_end = np.inf if max_duration is None else t0 + max_duration
        if t > t_end:
            break
        seq = parse_int(path, lineno, "seq", f[i_seq])
        if kind == "imu":
            close_frame()
            cur = None
            if imu_t and t <= imu_t[-1]:
                raise DataFormatError(path, lineno, "t_abs", f"non-increasing IMU stamp {t!r} after {imu_t[-1]!r}")
            imu_t.append(t)
            imu_v.append([parse_float(path, lineno, name, f[i]) for name, i in zip(_IMU_FIELDS, i_imu)])
            continue
        frame_idx = parse_int(path, lineno, "frame_idx", f[i_fr])
        lm = parse_int(path, lineno, "landmark_id", f[i_lm])
        uv = (parse_float(path, lineno, "u_norm", f[i_u]), parse_float(path, lineno, "v_norm", f[i_v]))
        if cur is not None and cur["seq"] == seq:
            if t != cur["t"]:
                raise DataFormatError(path, lineno, "t_abs", f"stamp {t!r} differs from its frame's {cur['t']!r}")
            if frame_idx != cur["frame_idx"]:
                raise DataFormatError(path, lineno, "frame_idx", f"{frame_idx} differs from its frame's {cur['frame_idx']}")
            if lm in cur["idset"]:
                raise DataFormatError(path, lineno, "landmark_id", f"feature {lm} repeated in frame {frame_idx}")
        else:
            close_frame()
            prev = frames[-1].t if frames else -np.inf
            if t <= prev:
                raise DataFormatError(path, lineno, "t_abs", f"non-increasing frame stamp {t!r} after {prev!r}")
            cur = {"seq": seq, "t": t, "frame_idx": frame_idx, "ids": [], "uv": [], "idset": set()}
        cur["ids"].append(lm)
        cur["uv"].append(uv)
        cur["idset"].add(lm)
    close_frame()

    def meta_float(key: str) -> float:
        if key not in meta:
            raise DataFormatError(path, None, key, "missing meta row")
        return parse_float(path, meta_line[key], key, meta[key])

    if meta.get("measurement_space", "normalized") != "normalized":
        raise DataFormatError(path, meta_line["measurement_space"], "measurement_space",
                              f"{meta['measurement_space'][:40]!r}, expected 'normalized'")  # fmt: skip
    intr = PinholeIntrinsics(*(meta_float(k) for k in _INTRINSIC_KEYS))
    e = [meta_float(k) for k in _EXTRINSIC_KEYS]
    q_wxyz = np.array(e[3:])
    nq = np.linalg.norm(q_wxyz)
    if not abs(nq - 1.0) <= 1e-3:
        raise DataFormatError(path, meta_line["T_ci_qw"], "T_ci_qw..T_ci_qz", f"quaternion norm {nq:.6g} is not 1")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q_wxyz[[1, 2, 3, 0]] / nq).as_matrix()
    T[:3, 3] = e[:3]
    eqf = {}
    for k, v in meta.items():
        if k.startswith("eqf."):
            val = _meta_value(v)
            if isinstance(val, float) and not np.isfinite(val):
                raise DataFormatError(path, meta_line[k], k, f"not finite: {v[:40]!r}")
            eqf[k] = val
    if not imu_t:
        raise DataFormatError(path, None, None, "no imu rows")
    a = np.array(imu_v, dtype=float).reshape(-1, 12)
    imu = ImuSamples(np.array(imu_t), a[:, 0:3], a[:, 3:6], a[:, 6:9], a[:, 9:12])
    t0 = meta_float("t0_abs") if "t0_abs" in meta else float(imu.t[0])
    return EqvioDataset(str(Path(path)), imu, frames, intr, T, t0, eqf, dict(meta))
