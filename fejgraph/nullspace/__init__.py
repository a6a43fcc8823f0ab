"""Rank and nullspace diagnostics of stacked whitened Jacobians.

Whether an estimator's information matrix ``A = J^T J`` has the nullspace of the true problem, on a
small instance with states marginalized:

- :mod:`.rank`: ``J`` stacked from whitened blocks, its numerical rank by column-pivoted QR and
  the residuals of analytic directions (:func:`nullspace_report`);
- :mod:`.charts`: GTSAM's Pose3 chart and the papers' world chart;
- :mod:`.analytic`: the unobservable directions (translation, rotation or yaw, scale) at a state;
- :mod:`.problem`: an instance with two estimates of every state and its BATCH / STANDARD / FEJ
  Jacobians (Dong-Si & Mourikis eq. 19-20; Chen et al. eq. 44-52);
- :mod:`.scenes`: the VO (stereo, mono) and VINS instances; :mod:`.summary`: the counts in both charts.
"""
from fejgraph.nullspace.analytic import BIAS, GAUGE_SIGMAS, POINT, POSE, VELOCITY, analytic_nullspace
from fejgraph.nullspace.charts import CHARTS, pose_jacobian_to_world, pose_tangent_to_gtsam, pose_tangent_to_world
from fejgraph.nullspace.problem import VARIANTS, NullspaceProblem
from fejgraph.nullspace.rank import (DEFAULT_RTOL, NullspaceReport, RankResult, nullspace_report, numerical_rank,
                                     stack_jacobian)
from fejgraph.nullspace.scenes import PROBLEMS, make_problem, vins_instance, vo_instance
from fejgraph.nullspace.summary import nullspace_summary

__all__ = [
    "DEFAULT_RTOL", "VARIANTS", "CHARTS", "PROBLEMS", "GAUGE_SIGMAS", "POSE", "POINT", "VELOCITY", "BIAS",
    "RankResult", "NullspaceReport", "NullspaceProblem",
    "stack_jacobian", "numerical_rank", "nullspace_report",
    "pose_jacobian_to_world", "pose_tangent_to_world", "pose_tangent_to_gtsam",
    "analytic_nullspace", "vo_instance", "vins_instance", "make_problem", "nullspace_summary",
]
