"""GTSAM's own Python examples ported to fixed-lag smoothing: ``build_port(name, n_steps, lag_steps)``.

Each port builds the factors, values and noise models its example builds, as a list of
:class:`Step` (new factors, new values, timestamps) for any fixed-lag smoother's ``update``;
:mod:`sims.gtsam_ports.replay` runs them through a smoother.
"""
from __future__ import annotations

import functools

from sims.gtsam_ports.common import Port, Step, first_marginalization, values_difference
from sims.gtsam_ports.imu import build_combined_imu, build_imu_isam2
from sims.gtsam_ports.kitti_gps import build_kitti_gps
from sims.gtsam_ports.pose_graphs import build_pose2, build_pose3
from sims.gtsam_ports.visual import build_visual

__all__ = ["PORTS", "build_port", "Port", "Step", "first_marginalization", "values_difference"]

#: example name -> builder (``_X1deferred``: the one deviation, made so that BFLS can run it; see
#: :func:`~sims.gtsam_ports.imu.build_imu_isam2`) ``(n_steps=None, lag_steps=10, seed=0) -> Port``
PORTS = {
    "Pose2ISAM2Example": build_pose2,
    "Pose3ISAM2Example": build_pose3,
    "VisualISAM2Example": build_visual,
    "ImuFactorISAM2Example": build_imu_isam2,
    "ImuFactorISAM2Example_X1deferred": functools.partial(build_imu_isam2, x1_with_its_factor=True),
    "IMUKittiExampleGPS": build_kitti_gps,
    "CombinedImuFactorExample": build_combined_imu,
}


def build_port(name: str, n_steps: int | None = None, lag_steps: int = 10, seed: int = 0) -> Port:
    """The port of GTSAM example ``name`` (a key of :data:`PORTS`); ``n_steps`` None: the example's length."""
    if name not in PORTS:
        raise KeyError(f"unknown port {name!r}; known: {', '.join(PORTS)}")
    return PORTS[name](n_steps=n_steps, lag_steps=lag_steps, seed=seed)
