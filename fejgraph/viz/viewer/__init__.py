"""Trajectories, sliding window, first estimates and consistency on the rerun viewer (extra ``viz``).

``rerun`` (``pip install -e ".[viz]"``, rerun-sdk 0.41) is imported inside the functions that
need it (:mod:`.recording`); importing this package does not require it. The logger
(:mod:`.logger`) and its entry points:

- :func:`log_live` (:mod:`.live`) wraps a running VO back end (any object with ``step``, ``pose``, ``point``,
  ``covariance``, e.g. :class:`fejgraph.backends.vo.SmootherVoBackend`) so that every step is logged
  right after it finishes; with a ``smoother`` attribute (our :class:`fejgraph.engine.Smoother`)
  the window, first estimates, marginalized clones and landmarks are logged as well;
- :func:`log_results_dir` (:mod:`.replay`) replays saved runs ``DIR/runs/<variant>/run_<k>.npz`` (trajectories,
  covariance ellipsoids, NEES and error series; the npz files hold no window state).
- :func:`log_aligned_run` logs a finished run scored against a reference without covariances
  (EuRoC, ``fejgraph euroc --rerun``): positions after alignment, the reference and the error series.

The VINS back ends (:mod:`fejgraph.backends.vins`, ``fejgraph vins --rerun``) go through :func:`log_live` too:
their ``step`` takes the clone's ``ImuKeys`` where the VO back ends take the pose key.

Time lines: ``step`` (sequence, the frame index ``k``) and ``t`` (duration, seconds).
Entity paths (``<v>`` the variant's name, e.g. ``fej``)::

    world                                   view coordinates (Z up), landmark classes (static)
    world/truth/landmarks                   true map (static, when known)
    world/truth/trajectory, world/truth/pose
    world/estimate/<v>/trajectory           latest-pose estimates so far (line strip)
    world/estimate/<v>/pose                 latest pose (transform and axes)
    world/estimate/<v>/covariance           position ellipsoid of the latest pose (``sigma`` std devs)
    world/estimate/<v>/window               active clones (class: active / first estimate)
    world/estimate/<v>/window/covariance    their ellipsoids (``window_covariances=True``)
    world/estimate/<v>/first_estimates/poses      first estimates of clones (the FEJ points)
    world/estimate/<v>/first_estimates/landmarks  first estimates of landmarks
    world/estimate/<v>/first_estimates/offsets    first estimate -> current estimate segments
    world/estimate/<v>/marginalized/poses   clones already marginalized, at their last estimate
    world/estimate/<v>/landmarks            landmarks coloured by state: active, first-estimated, marginalized
    world/estimate/<v>/position             latest aligned position (log_aligned_run; no orientation, no covariance)
    world/truth/position                    reference position of the step (log_aligned_run)
    metrics/<v>/nees, nees_rot, nees_pos    NEES of the latest pose (6, 3, 3 dof; fejgraph.metrics)
    metrics/<v>/pos_err_m, rot_err_deg      position error [m], rotation error [deg]
    metrics/<v>/step_ms                     optimization + marginalization time [ms]
    metrics/chi2_95/lower, upper            95 % chi-square interval of a single run's 6-dof NEES
"""
from fejgraph.viz.viewer.live import LiveLoggingBackend, log_aligned_run, log_live
from fejgraph.viz.viewer.logger import RerunLogger, RerunOptions, StateClass
from fejgraph.viz.viewer.recording import RerunUnavailableError, hex_to_rgb, open_recording, require_rerun
from fejgraph.viz.viewer.replay import ReplayResult, load_results_run, log_results_dir

__all__ = [
    "RerunUnavailableError",
    "StateClass",
    "RerunOptions",
    "RerunLogger",
    "LiveLoggingBackend",
    "ReplayResult",
    "open_recording",
    "require_rerun",
    "hex_to_rgb",
    "log_live",
    "log_aligned_run",
    "log_results_dir",
    "load_results_run",
]
