"""Feature front ends: what the smoother is given per frame.

- :mod:`fejgraph.frontend.gating`: chi-square gate of new measurements at the predicted state, and
  pose-only refinement of the prediction before it;
- :mod:`fejgraph.frontend.triangulation`: two-view geometry of normalized observations (DLT, ray angle);
- :mod:`fejgraph.frontend.mono_tracker`: monocular feature ids to landmark keys (gate, triangulation,
  restarts), shared by the simulated VINS study and the EuRoC runs.
"""
from fejgraph.frontend.gating import GateResult, chi2_threshold, gate, gate_observations, innovation, refine_pose
from fejgraph.frontend.mono_tracker import MonoFeatureTracker, TrackerCounts, camera_point
from fejgraph.frontend.triangulation import ray_angle_deg, triangulate_dlt

__all__ = ["GateResult", "chi2_threshold", "innovation", "gate", "refine_pose", "gate_observations",
           "MonoFeatureTracker", "TrackerCounts", "camera_point", "ray_angle_deg", "triangulate_dlt"]
