"""``VisualISAM2Example`` as fixed-lag steps.

From the example: ``Cal3_S2(50, 50, 0, 50, 50)``, one-pixel isotropic projection noise,
``SFMdata.createPoints()`` (the eight corners of a cube) seen by ``SFMdata.createPoses()``
(a circle of radius 30 at pi/4 intervals, facing the centre), one noise-free
``GenericProjectionFactorCal3_S2`` per pose and point, the priors on ``X(0)`` and ``L(0)``, the
perturbed initial values, and the first update after the second frame (frames 0 and 1
together), then one update per frame; its ``iSAM2Params`` (relinearize threshold 0.01, skip 1).

What the port decides: poses are stamped with their frame number and every landmark is
re-stamped at each frame that observes it (all of them, every frame), so the window holds
the last ``lag_steps`` poses and all eight landmarks; past the example's eight frames the
camera keeps circling (``createPoses(steps=n)``, the same ``delta``). The example's second
``isam.update()`` per frame (an extra iSAM2 iteration) has no fixed-lag counterpart.
"""
from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from sims.gtsam_ports.common import Port, Step, example_module, lag_time

__all__ = ["build_visual"]

EXAMPLE_STEPS = 7          # eight frames, the first update holds two


def _isam2_params() -> gtsam.ISAM2Params:
    p = gtsam.ISAM2Params()              # as the example
    p.setRelinearizeThreshold(0.01)
    p.relinearizeSkip = 1
    return p


def build_visual(n_steps: int | None = None, lag_steps: int = 10, seed: int = 0) -> Port:
    """``VisualISAM2Example``; ``n_steps`` updates (``n_steps + 1`` frames). ``seed`` is unused (no noise)."""
    SFMdata = example_module("SFMdata")
    n_steps = n_steps or EXAMPLE_STEPS
    K = gtsam.Cal3_S2(50.0, 50.0, 0.0, 50.0, 50.0)
    measurement_noise = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    points = SFMdata.createPoints()
    poses = SFMdata.createPoses(steps=n_steps + 1)
    steps = []
    graph, initial, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
    for i, pose in enumerate(poses):
        for j, point in enumerate(points):
            camera = gtsam.PinholeCameraCal3_S2(pose, K)
            measurement = camera.project(point)
            graph.push_back(gtsam.GenericProjectionFactorCal3_S2(measurement, measurement_noise, X(i), L(j), K))
            stamps[L(j)] = float(i)
        initial.insert(X(i), pose.compose(gtsam.Pose3(gtsam.Rot3.Rodrigues(-0.1, 0.2, 0.25),
                                                      gtsam.Point3(0.05, -0.10, 0.20))))
        stamps[X(i)] = float(i)
        if i == 0:
            pose_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1, 0.1, 0.1, 0.3, 0.3, 0.3]))
            graph.push_back(gtsam.PriorFactorPose3(X(0), poses[0], pose_noise))
            point_noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
            graph.push_back(gtsam.PriorFactorPoint3(L(0), points[0], point_noise))
            for j, point in enumerate(points):
                initial.insert(L(j), gtsam.Point3(point[0] - 0.25, point[1] + 0.20, point[2] + 0.15))
        else:
            steps.append(Step(graph, initial, stamps))
            graph, initial, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
    return Port("VisualISAM2Example", steps, lag_time(lag_steps, 1.0), lag_steps, _isam2_params, EXAMPLE_STEPS,
                "landmarks re-stamped at every frame that sees them; the camera keeps circling")
