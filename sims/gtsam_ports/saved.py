"""Per-step estimates of a replay saved to JSON and compared with another run's (another branch, another day).

Each value is stored by its GTSAM type and the numbers that rebuild it (Pose2: x, y, theta; Pose3:
the 4x4 matrix; NavState: the pose matrix and the velocity; a bias: accelerometer and gyroscope;
points and vectors: their entries), so the difference is taken in GTSAM's chart, as
:func:`~sims.gtsam_ports.common.values_difference` does: ``max |a.localCoordinates(b)|`` over the
keys both hold, per step.
"""
from __future__ import annotations

import json
from pathlib import Path

import gtsam
import numpy as np

from custom_factors.values import typed_value, value_type
from fejgraph.io.results import write_json
from sims.gtsam_ports.common import values_difference

__all__ = ["encode_values", "decode_values", "save_estimates", "load_estimates", "estimates_difference"]


def _encode(v, type_name: str) -> list:
    if type_name == "Pose2":
        return [v.x(), v.y(), v.theta()]
    if type_name in ("Pose3", "Rot3", "Rot2"):
        return np.asarray(v.matrix(), float).ravel().tolist()
    if type_name == "NavState":
        return np.asarray(v.pose().matrix(), float).ravel().tolist() + np.asarray(v.velocity(), float).tolist()
    if type_name == "ConstantBias":
        return np.asarray(v.vector(), float).tolist()
    if type_name == "Double":
        return [float(v)]
    return np.asarray(v, float).ravel().tolist()


def _decode(type_name: str, x: list):
    a = np.asarray(x, float)
    if type_name == "Pose2":
        return gtsam.Pose2(*a)
    if type_name == "Pose3":
        return gtsam.Pose3(a.reshape(4, 4))
    if type_name == "Rot3":
        return gtsam.Rot3(a.reshape(3, 3))
    if type_name == "Rot2":
        return gtsam.Rot2.fromCosSin(a[0], a[2])
    if type_name == "NavState":
        pose = gtsam.Pose3(a[:16].reshape(4, 4))
        return gtsam.NavState(pose.rotation(), pose.translation(), a[16:])
    if type_name == "ConstantBias":
        return gtsam.imuBias.ConstantBias(a[:3], a[3:])
    if type_name == "Double":
        return float(a[0])
    return a


def encode_values(values: gtsam.Values) -> list:
    """``[[key, type, numbers], ...]`` of every value."""
    dims = values.dims()
    out = []
    for k in values.keys():
        k = int(k)
        t = value_type(values, k, int(dims[k]))
        out.append([k, t, _encode(typed_value(values, k, t), t)])
    return out


def decode_values(items: list) -> gtsam.Values:
    out = gtsam.Values()
    for k, t, x in items:
        v = _decode(t, x)
        if t == "Point3":
            out.insertPoint3(int(k), v)
        else:
            out.insert(int(k), v)
    return out


def save_estimates(path, runs: dict) -> None:
    """``runs``: name -> list of per-step ``gtsam.Values``; written as JSON."""
    data = {name: [encode_values(v) for v in estimates] for name, estimates in runs.items()}
    write_json(path, data)


def load_estimates(path) -> dict:
    """name -> list of per-step encoded values (decode on use with :func:`decode_values`)."""
    return json.loads(Path(path).read_text())


def estimates_difference(saved: list, estimates: list) -> tuple[float, int]:
    """(max over the common steps of :func:`values_difference`, number of steps compared)."""
    n = min(len(saved), len(estimates))
    diffs = [values_difference(decode_values(saved[k]), estimates[k]) for k in range(n)]
    diffs = [d for d in diffs if np.isfinite(d)]
    return (max(diffs) if diffs else float("nan")), n
