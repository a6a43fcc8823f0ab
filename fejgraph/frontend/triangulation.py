"""Two-view geometry of normalized observations, shared by the simulated and the real-data front ends.

An observation ``z = (x/z, y/z)`` of a point seen from camera pose ``T_world_cam`` (4x4).
"""
from __future__ import annotations

import numpy as np

__all__ = ["ray_angle_deg", "triangulate_dlt"]


def ray_angle_deg(Ts, zs) -> float:
    """Angle [deg] between the world-frame rays of the first and the last observation."""
    d = [T[:3, :3] @ np.array([z[0], z[1], 1.0]) for T, z in zip(Ts, zs)]
    d = [v / np.linalg.norm(v) for v in d]
    return float(np.degrees(np.arccos(np.clip(np.dot(d[0], d[-1]), -1, 1))))


def triangulate_dlt(Ts, zs) -> np.ndarray:
    """Linear DLT: rows ``x P3 - P1``, ``y P3 - P2`` with ``P = [R^T | -R^T t]`` of each ``T_world_cam``;
    NaN when the solution lies at infinity (callers check finiteness)."""
    rows = []
    for T, z in zip(Ts, zs):
        Rt = T[:3, :3].T
        P = np.hstack([Rt, (-Rt @ T[:3, 3])[:, None]])
        rows += [z[0] * P[2] - P[0], z[1] * P[2] - P[1]]
    h = np.linalg.svd(np.asarray(rows))[2][-1]
    return h[:3] / h[3] if h[3] != 0 else np.full(3, np.nan)
