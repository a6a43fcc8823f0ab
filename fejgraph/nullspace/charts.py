"""GTSAM's Pose3 chart and the papers' world chart, for Jacobian columns and tangent vectors.

GTSAM's Pose3 chart perturbs ``T = (R, t)`` as ``T Exp([w, v]) ~ (R Exp(w), t + R v)``
(body-frame translation); the papers' "world" chart as ``(R Exp(w), t + dt)``. Hence
``v = R^T dt`` and, for the Jacobian columns of a pose block linearized at ``R``,
``H_world = H_gtsam diag(I, R^T)`` (:func:`pose_jacobian_to_world`); tangent vectors map as
``[w; dt] = [w; R v]``. Points and velocities are additive in both. Each factor's block is
converted with the rotation *at which that block was linearized*, which is why the charts give
different counts once two estimates of a pose mix (VINS STANDARD: 1 in GTSAM's chart, 3 in the
world chart).
"""
from __future__ import annotations

import numpy as np

__all__ = ["CHARTS", "pose_jacobian_to_world", "pose_tangent_to_world", "pose_tangent_to_gtsam"]

CHARTS = ("gtsam", "world")


def _diag_I_Rt(R):
    R = np.asarray(R, dtype=float)
    M = np.zeros(R.shape[:-2] + (6, 6))
    M[..., :3, :3] = np.eye(3)
    M[..., 3:, 3:] = np.swapaxes(R, -1, -2)
    return M


def pose_jacobian_to_world(H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Pose columns from GTSAM's chart to the world chart: ``H_world = H diag(I, R^T)`` (``v = R^T dt``).

    ``H`` is (..., m, 6) in ``[w, v]`` order, ``R`` the (..., 3, 3) rotation at which ``H`` was linearized.
    """
    return np.asarray(H) @ _diag_I_Rt(R)


def pose_tangent_to_world(xi: np.ndarray, R: np.ndarray) -> np.ndarray:
    """GTSAM tangent ``[w; v]`` (6,) or (6, k) to the world chart ``[w; R v]``."""
    out = np.array(xi, dtype=float)
    out[3:6] = np.asarray(R) @ out[3:6]
    return out


def pose_tangent_to_gtsam(xi_world: np.ndarray, R: np.ndarray) -> np.ndarray:
    """World tangent ``[w; dt]`` to GTSAM's ``[w; R^T dt]``."""
    out = np.array(xi_world, dtype=float)
    out[3:6] = np.asarray(R).T @ out[3:6]
    return out
