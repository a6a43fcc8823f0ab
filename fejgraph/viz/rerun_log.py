"""Trajectories, sliding window, first estimates and consistency on the rerun viewer (extra ``viz``).

``rerun`` (``pip install -e ".[viz]"``, rerun-sdk 0.41) is imported inside the functions that
need it; importing this module does not require it. Two entry points:

- :func:`log_live` wraps a running VO back end (any object with ``step``, ``pose``, ``point``,
  ``covariance``, e.g. :class:`sims.vo_run.SmootherVoBackend`) so that every step is logged
  right after it finishes; with a ``smoother`` attribute (our :class:`SlidingWindowSmoother`)
  the window, first estimates, marginalized clones and landmarks are logged as well;
- :func:`log_results_dir` replays saved runs ``DIR/runs/<variant>/run_<k>.npz`` (trajectories,
  covariance ellipsoids, NEES and error series; the npz files hold no window state).
- :func:`log_aligned_run` logs a finished run scored against a reference without covariances
  (EuRoC, ``fejgraph euroc --rerun``): positions after alignment, the reference and the error series.

The VINS back ends (``sims.vins_run``, ``fejgraph vins --rerun``) go through :func:`log_live` too:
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

Position covariance in the world frame: with GTSAM's chart ``T = T_est Exp([w, v])`` the
position is ``p_est + R_est v`` to first order, so ``S = R_est P_vv R_est^T`` (``P_vv = P[3:, 3:]``);
the ellipsoid's half-axes are ``sigma sqrt(eig(S))`` along the eigenvectors.

A marginalized state leaves the smoother; it is shown at the last estimate the logger saw,
i.e. that of the step before it was marginalized.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from fejgraph.errors import DataFormatError, FejgraphError, key_name
from fejgraph.metrics import RunRecord, chi2_band, nees, nees_pos_world, nees_rot, pose_errors

__all__ = [
    "RerunUnavailableError",
    "StateClass",
    "RerunOptions",
    "RerunLogger",
    "LiveLoggingBackend",
    "ReplayResult",
    "open_recording",
    "log_live",
    "log_aligned_run",
    "log_results_dir",
    "load_results_run",
]


class RerunUnavailableError(FejgraphError, ImportError):
    """rerun-sdk is not installed (extra ``viz``)."""


class StateClass(IntEnum):
    """Class ids of logged states (colours and labels in the viewer's annotation context)."""

    ACTIVE = 0          #: in the window, Jacobians at the current estimate
    FIRST_ESTIMATE = 1  #: in the window with a first estimate (FEJ: Jacobians there)
    MARGINALIZED = 2    #: left the window (marginalized)


_CLASS_COLORS = {StateClass.ACTIVE: (0, 158, 115), StateClass.FIRST_ESTIMATE: (230, 159, 0),
                 StateClass.MARGINALIZED: (150, 150, 150)}
_TRUTH_COLOR = (60, 60, 60)


@dataclass(frozen=True)
class RerunOptions:
    """What the logger draws."""

    sigma: float = 3.0                     #: ellipsoid half-axes in standard deviations
    window_covariances: bool = False       #: an ellipsoid per active clone (one covariance query per clone and step)
    landmarks: bool = True                 #: log landmarks and their first estimates
    landmark_chars: tuple[str, ...] = ("l",)  #: symbol characters of landmark keys (Point3 keys; ``v`` velocities are not)
    max_marginalized_landmarks: int = 20000  #: keep at most this many marginalized landmarks on screen
    axis_length_m: float = 0.3             #: length of the pose axes


def _rr():
    try:
        import rerun as rr
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise RerunUnavailableError(f"the rerun viewer needs rerun-sdk (pip install -e \".[viz]\"): {exc}") from None
    return rr


def open_recording(save: str | Path | None = None, spawn: bool = False, *, application_id: str = "fejgraph",
                   recording_id: str | None = None):
    """A new ``rr.RecordingStream`` that writes to ``save`` (an ``.rrd`` file), or spawns a viewer
    (``spawn=True``), or, with neither, buffers in memory (e.g. for ``rec.notebook_show()``)."""
    rr = _rr()
    if save is not None and spawn:
        raise ValueError("open_recording: give either save or spawn, not both")
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if save is not None:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(save))
    elif spawn:
        rec.spawn()
    return rec


def _position_ellipsoid(T: np.ndarray, P: np.ndarray, sigma: float):
    """(center, half_sizes, quaternion xyzw) of the world-frame position covariance ``R P_vv R^T``."""
    from scipy.spatial.transform import Rotation

    R = T[:3, :3]
    S = R @ P[3:, 3:] @ R.T
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return T[:3, 3], sigma * np.sqrt(np.clip(w, 0.0, None)), Rotation.from_matrix(V).as_quat()


def _step_metrics(T_est: np.ndarray, T_true: np.ndarray, P: np.ndarray) -> dict[str, float]:
    xi = pose_errors(T_est, T_true)
    return {"nees": float(nees(xi, P)), "nees_rot": float(nees_rot(xi, P)),
            "nees_pos": float(nees_pos_world(T_est, T_true, P)),
            "pos_err_m": float(np.linalg.norm(T_true[:3, 3] - T_est[:3, 3])),
            "rot_err_deg": float(np.degrees(np.linalg.norm(xi[:3])))}


def _rgb(hex_color: str) -> tuple[int, int, int]:
    h = hex_color.lstrip("#")
    return tuple(int(h[i:i + 2], 16) for i in (0, 2, 4))


@dataclass
class _VariantTrack:
    color: tuple[int, int, int]
    positions: list = field(default_factory=list)     # latest-pose positions so far
    last_value: dict = field(default_factory=dict)    # key -> ("pose" | "landmark", last seen position)
    steps: int = 0


class RerunLogger:
    """Logs steps of one or more estimator variants into one recording (see the module docstring).

    ``recording`` is an ``rr.RecordingStream`` (:func:`open_recording`). The truth and the
    chi-square interval are logged once per step, however many variants share the recording.
    """

    def __init__(self, recording, options: RerunOptions = RerunOptions()):
        self.rr = _rr()
        self.rec = recording
        self.options = options
        self._tracks: dict[str, _VariantTrack] = {}
        self._truth_steps: set[int] = set()
        self._truth_map = False
        self._truth_positions: dict[int, np.ndarray] = {}
        self._chi2 = chi2_band(6, 1, 0.95)
        rr = self.rr
        recording.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        recording.log("world", rr.AnnotationContext([
            rr.ClassDescription(info=rr.AnnotationInfo(int(c), c.name.lower().replace("_", " "), _CLASS_COLORS[c]))
            for c in StateClass]), static=True)
        for name, col in (("lower", (120, 120, 120)), ("upper", (120, 120, 120))):
            recording.log(f"metrics/chi2_95/{name}", rr.SeriesLines(colors=[col], names=[f"chi2 95% {name}"]), static=True)

    # ------------------------------------------------------------------ pieces
    def _track(self, variant: str,
               metrics: Sequence[str] = ("nees", "nees_rot", "nees_pos", "pos_err_m", "rot_err_deg", "step_ms")
               ) -> _VariantTrack:
        if variant not in self._tracks:
            from fejgraph.viz.plots import variant_style

            color = _rgb(variant_style(variant, len(self._tracks))["color"])
            self._tracks[variant] = _VariantTrack(color)
            for m in metrics:
                self.rec.log(f"metrics/{variant}/{m}", self.rr.SeriesLines(colors=[color], names=[f"{variant} {m}"]),
                             static=True)
        return self._tracks[variant]

    def set_time(self, k: int, t: float) -> None:
        self.rec.set_time("step", sequence=int(k))
        self.rec.set_time("t", duration=float(t))

    def log_truth_map(self, points_world: np.ndarray) -> None:
        """The true landmarks (static, logged once)."""
        if self._truth_map:
            return
        self._truth_map = True
        pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
        self.rec.log("world/truth/landmarks", self.rr.Points3D(pts, colors=[_TRUTH_COLOR], radii=0.02), static=True)

    def log_truth(self, k: int, t: float, T_true: np.ndarray) -> None:
        """The true pose of step ``k`` and the true trajectory up to it (once per step)."""
        if k in self._truth_steps:
            return
        rr = self.rr
        self._truth_steps.add(k)
        self._truth_positions[k] = np.asarray(T_true, dtype=float)[:3, 3].copy()
        self.set_time(k, t)
        pts = np.array([self._truth_positions[i] for i in sorted(self._truth_positions) if i <= k])
        self.rec.log("world/truth/trajectory", rr.LineStrips3D([pts], colors=[_TRUTH_COLOR], radii=0.01))
        self.rec.log("world/truth/pose", rr.Transform3D(translation=T_true[:3, 3], mat3x3=T_true[:3, :3]),
                     rr.TransformAxes3D(self.options.axis_length_m))
        lo, hi = self._chi2
        self.rec.log("metrics/chi2_95/lower", rr.Scalars(lo))
        self.rec.log("metrics/chi2_95/upper", rr.Scalars(hi))

    def log_truth_position(self, k: int, t: float, p_true: np.ndarray) -> None:
        """The reference position of step ``k`` and the reference trajectory up to it (once per step; no pose,
        no chi-square band: for references without orientation or covariance, see :func:`log_aligned_run`)."""
        if k in self._truth_steps:
            return
        rr = self.rr
        self._truth_steps.add(k)
        self._truth_positions[k] = np.asarray(p_true, dtype=float).reshape(3).copy()
        self.set_time(k, t)
        pts = np.array([self._truth_positions[i] for i in sorted(self._truth_positions) if i <= k])
        self.rec.log("world/truth/trajectory", rr.LineStrips3D([pts], colors=[_TRUTH_COLOR], radii=0.01))
        self.rec.log("world/truth/position", rr.Points3D([self._truth_positions[k]], colors=[_TRUTH_COLOR], radii=0.03))

    def log_step(self, variant: str, k: int, t: float, T_true: np.ndarray, T_est: np.ndarray, P: np.ndarray,
                 step_ms: float | None = None) -> dict[str, float]:
        """Latest-pose part of step ``k``: truth, trajectory, pose, ellipsoid and the scalar series.

        Returns the step's metrics ``{"nees", "nees_rot", "nees_pos", "pos_err_m", "rot_err_deg"}``.
        """
        rr = self.rr
        T_true, T_est, P = (np.asarray(a, dtype=float) for a in (T_true, T_est, P))
        self.log_truth(k, t, T_true)
        tr = self._track(variant)
        tr.steps += 1
        self.set_time(k, t)
        base = f"world/estimate/{variant}"
        color = tr.color
        tr.positions.append(T_est[:3, 3].copy())
        self.rec.log(f"{base}/trajectory", rr.LineStrips3D([np.array(tr.positions)], colors=[color], radii=0.01))
        self.rec.log(f"{base}/pose", rr.Transform3D(translation=T_est[:3, 3], mat3x3=T_est[:3, :3]),
                     rr.TransformAxes3D(self.options.axis_length_m))
        if np.all(np.isfinite(P)) and np.all(np.isfinite(T_est)):  # a failed covariance shows no ellipsoid
            c, h, q = _position_ellipsoid(T_est, P, self.options.sigma)
            self.rec.log(f"{base}/covariance", rr.Ellipsoids3D(centers=[c], half_sizes=[h], quaternions=[q],
                                                               colors=[color], fill_mode="majorwireframe"))
        else:
            self.rec.log(f"{base}/covariance", rr.Clear(recursive=False))
        m = _step_metrics(T_est, T_true, P)
        if step_ms is not None:
            m["step_ms"] = float(step_ms)
        for name, value in m.items():
            self.rec.log(f"metrics/{variant}/{name}", rr.Scalars(value if np.isfinite(value) else np.nan))
        return m

    def log_scalar(self, variant: str, k: int, t: float, name: str, value: float) -> None:
        """One scalar series point ``metrics/<variant>/<name>`` at step ``k`` (NaN where not finite)."""
        self.set_time(k, t)
        self.rec.log(f"metrics/{variant}/{name}", self.rr.Scalars(value if np.isfinite(value) else np.nan))

    def log_smoother_state(self, variant: str, k: int, t: float, smoother, covariance=None) -> None:
        """Window, first estimates, marginalized clones and landmarks of a :class:`SlidingWindowSmoother`
        or a :class:`fejgraph.engine.Smoother`.

        ``covariance(key)`` (default ``smoother.covariance``) is used for the window ellipsoids
        when ``options.window_covariances``.
        """
        rr, opt = self.rr, self.options
        tr = self._track(variant)
        self.set_time(k, t)
        base = f"world/estimate/{variant}"
        states = _window_states(smoother)
        poses = sorted(k for k, (kind, _, _) in states.items() if kind == "Pose3")
        lms = [k for k, (kind, _, _) in states.items() if kind == "Point3" and key_name(k)[:1] in opt.landmark_chars]
        val = {key: states[key][1] for key in poses + lms}
        fe = {key: states[key][2] for key in poses + lms}
        pos = {key: (v[:3, 3] if v.ndim == 2 else v) for key, v in val.items()}
        fe_pos = {key: (v[:3, 3] if v.ndim == 2 else v) for key, v in fe.items() if v is not None}
        cls = lambda key: int(StateClass.FIRST_ESTIMATE if key in fe_pos else StateClass.ACTIVE)  # noqa: E731

        if poses:
            self.rec.log(f"{base}/window", rr.Points3D([pos[x] for x in poses], class_ids=[cls(x) for x in poses],
                                                       labels=[key_name(x) for x in poses], radii=0.05,
                                                       show_labels=False))
        else:
            self.rec.log(f"{base}/window", rr.Points3D(np.zeros((0, 3))))
        if opt.window_covariances and poses:
            cov = covariance or smoother.covariance
            ell = [_position_ellipsoid(val[x], cov(x), opt.sigma) for x in poses]
            self.rec.log(f"{base}/window/covariance", rr.Ellipsoids3D(
                centers=[e[0] for e in ell], half_sizes=[e[1] for e in ell], quaternions=[e[2] for e in ell],
                class_ids=[cls(x) for x in poses], fill_mode="majorwireframe"))

        fe_poses = [x for x in poses if x in fe_pos]
        fe_lms = [x for x in lms if x in fe_pos] if opt.landmarks else []
        fej = getattr(smoother, "fej", None)
        if fej is None:  # the engine core: its variant says
            fej = getattr(getattr(smoother, "variant", None), "uses_fej", True)
        if fej:  # STANDARD / FIXED / BATCH record no first estimates
            self._log_first_estimates(base, fe_poses, fe_lms, fe_pos, pos)
        self._log_marginalized(base, tr, smoother.marginalized, lms, pos, cls)
        for x in poses:
            tr.last_value[x] = ("pose", pos[x].copy())
        for x in lms:
            tr.last_value[x] = ("landmark", pos[x].copy())

    def _log_first_estimates(self, base, fe_poses, fe_lms, fe_pos, pos) -> None:
        rr, fe_id = self.rr, int(StateClass.FIRST_ESTIMATE)
        self.rec.log(f"{base}/first_estimates/poses", rr.Points3D(
            np.array([fe_pos[x] for x in fe_poses]).reshape(-1, 3), radii=0.04, class_ids=[fe_id] * len(fe_poses)))
        if self.options.landmarks:
            self.rec.log(f"{base}/first_estimates/landmarks", rr.Points3D(
                np.array([fe_pos[x] for x in fe_lms]).reshape(-1, 3), radii=0.03, class_ids=[fe_id] * len(fe_lms)))
        segs = [np.stack([fe_pos[x], pos[x]]) for x in fe_poses + fe_lms]
        self.rec.log(f"{base}/first_estimates/offsets", rr.LineStrips3D(segs, radii=0.005, class_ids=[fe_id] * len(segs)))

    def _log_marginalized(self, base, tr: "_VariantTrack", marginalized, lms, pos, cls) -> None:
        rr, m_id = self.rr, int(StateClass.MARGINALIZED)
        gone = [key for key in marginalized if key in tr.last_value]
        marg_poses = sorted(x for x in gone if tr.last_value[x][0] == "pose")
        self.rec.log(f"{base}/marginalized/poses", rr.Points3D(
            np.array([tr.last_value[x][1] for x in marg_poses]).reshape(-1, 3), radii=0.04,
            class_ids=[m_id] * len(marg_poses)))
        if self.options.landmarks:
            marg_lms = sorted(x for x in gone if tr.last_value[x][0] == "landmark")
            marg_lms = marg_lms[len(marg_lms) - self.options.max_marginalized_landmarks:] \
                if len(marg_lms) > self.options.max_marginalized_landmarks else marg_lms
            pts = [pos[x] for x in lms] + [tr.last_value[x][1] for x in marg_lms]
            ids = [cls(x) for x in lms] + [m_id] * len(marg_lms)
            self.rec.log(f"{base}/landmarks", rr.Points3D(np.array(pts).reshape(-1, 3), class_ids=ids, radii=0.03))

    def steps_logged(self, variant: str) -> int:
        """Number of steps logged for ``variant``."""
        return self._tracks[variant].steps if variant in self._tracks else 0

    def close(self) -> None:
        """Flush the recording (the ``.rrd`` file is complete afterwards) and detach its sink."""
        self.rec.flush()
        self.rec.disconnect()


# ---------------------------------------------------------------------------- live

def _window_states(smoother) -> dict:
    """``key -> (kind, value, first estimate or None)`` of the poses (4x4) and 3-vectors of a window:
    the kernel smoother's state, or a :class:`fejgraph.engine.Smoother`'s values and first estimates."""
    st = getattr(smoother, "state", None)
    if st is not None:
        return {k: (st.kind(k), st.value(k), st.first_estimate(k)) for k in st.keys()}
    from fejgraph.engine.value_types import value_type

    out = {}
    vals, first = smoother.values, smoother.first
    for k in smoother.keys():
        t = value_type(vals, k)
        if t == "Pose3":
            out[k] = ("Pose3", vals.atPose3(k).matrix(), first.atPose3(k).matrix() if first.exists(k) else None)
        elif t in ("Point3", "Vector") and smoother.dims[k] == 3:
            out[k] = ("Point3", np.asarray(vals.atPoint3(k), float),
                      np.asarray(first.atPoint3(k), float) if first.exists(k) else None)
    return out


class LiveLoggingBackend:
    """A VO back end that logs each step to a :class:`RerunLogger` after running it (see :func:`log_live`)."""

    def __init__(self, backend, logger: RerunLogger, variant: str, T_true: np.ndarray, times: np.ndarray):
        self.backend, self.logger, self.variant = backend, logger, variant
        self.T_true, self.times = np.asarray(T_true, dtype=float), np.asarray(times, dtype=float)
        self._monitored = 0       # observability-monitor records already logged

    def step(self, k, pose_key, pose_guess, new_landmarks, measurements) -> float:
        ms = self.backend.step(k, pose_key, pose_guess, new_landmarks, measurements)
        pose_key = getattr(pose_key, "pose", pose_key)  # VINS back ends take the clone's ImuKeys
        b, t = self.backend, float(self.times[k])
        T_est = b.pose(pose_key).matrix()
        self.logger.log_step(self.variant, k, t, self.T_true[k], T_est, b.covariance(pose_key), ms)
        sm = getattr(b, "smoother", None)
        if sm is not None and (hasattr(sm, "state") or hasattr(sm, "key_slots")):  # our smoother (either core)
            self.logger.log_smoother_state(self.variant, k, t, sm)
        mon = getattr(sm, "monitor", None)
        if mon is not None and len(mon.injected) > self._monitored:   # a marginalization this step
            self._monitored = len(mon.injected)
            self.logger.log_scalar(self.variant, k, t, "spurious_information", mon.injected[-1])
        return ms

    def pose(self, key):
        return self.backend.pose(key)

    def point(self, key):
        return self.backend.point(key)

    def covariance(self, key):
        return self.backend.covariance(key)

    def __getattr__(self, name: str) -> Any:  # anything else the driver asks of the back end
        return getattr(self.backend, name)


def log_live(dataset, backend, logger: RerunLogger, variant: str | None = None, *, T_true=None, times=None,
             points_world=None) -> LiveLoggingBackend:
    """Wrap ``backend`` so that a driver such as :func:`sims.vo_run.run_vo` (or :func:`sims.vins_run.run_vins`)
    logs every step live.

    Args:
        dataset: the simulated run (``T_world_cam`` (n, 4, 4) and ``times`` (n,); ``points_world``
            (m, 3), if present, is logged as the true map).
        backend: the VO / VINS back end; with a ``smoother`` attribute its state is logged after each step.
        logger: where to log.
        variant: entity name (default ``backend.variant.value`` or ``"estimate"``).
        T_true, times, points_world: the truth (n, 4, 4) of what ``backend.pose`` estimates, the time
            line's seconds (n,) and the true map, instead of the dataset's attributes (e.g. a VINS
            dataset: body poses, ``t_cam - t_cam[0]``, ``features_world``).

    Example::

        log = RerunLogger(open_recording(save="run.rrd"))
        record = run_vo(ds, log_live(ds, SmootherVoBackend(Variant.FEJ, ds.camera_model, False), log))
        log.close()
    """
    if variant is None:
        v = getattr(backend, "variant", None)
        variant = getattr(v, "value", None) or (str(v) if v is not None else "estimate")
    points_world = getattr(dataset, "points_world", None) if points_world is None else points_world
    if points_world is not None:
        logger.log_truth_map(points_world)
    return LiveLoggingBackend(backend, logger, variant, dataset.T_world_cam if T_true is None else T_true,
                              dataset.times if times is None else times)


def log_aligned_run(logger: RerunLogger, variant: str, series: Mapping, ref_stamps: np.ndarray,
                    t0: float = 0.0, max_dt: float = 0.01) -> int:
    """Log a finished run scored against a reference, one step per associated pose; returns the steps logged.

    ``series``: :func:`fejgraph.realdata.report.evaluate_trajectory`'s (``t`` reference stamps of
    the pairs, ``aligned`` (m, 3) estimated positions after the alignment, ``ref`` (m, 3),
    ``pos_err_m``, ``rot_err_deg`` or ``None``). Time lines: ``step`` = index of the pair's stamp
    in ``ref_stamps`` counted from the first stamp at or after ``t0 - max_dt`` (so runs of several
    variants share steps), ``t`` = stamp ``- t0``. Entities: ``world/truth/trajectory`` and
    ``world/truth/position`` (once per step), ``world/estimate/<v>/trajectory`` and ``/position``,
    ``metrics/<v>/pos_err_m`` (and ``rot_err_deg`` with orientation).
    """
    rr = logger.rr
    stamps = np.asarray(ref_stamps, dtype=float)
    t = np.asarray(series["t"], dtype=float)
    steps = np.searchsorted(stamps, t - 1e-9) - int(np.searchsorted(stamps, t0 - max_dt))
    aligned, ref = np.asarray(series["aligned"], float), np.asarray(series["ref"], float)
    errs = {"pos_err_m": series["pos_err_m"]}
    if series.get("rot_err_deg") is not None:
        errs["rot_err_deg"] = series["rot_err_deg"]
    tr = logger._track(variant, tuple(errs))
    base = f"world/estimate/{variant}"
    for i, k in enumerate(steps.tolist()):
        logger.log_truth_position(k, t[i] - t0, ref[i])
        logger.set_time(k, t[i] - t0)
        tr.steps += 1
        tr.positions.append(aligned[i])
        logger.rec.log(f"{base}/trajectory", rr.LineStrips3D([np.array(tr.positions)], colors=[tr.color], radii=0.01))
        logger.rec.log(f"{base}/position", rr.Points3D([aligned[i]], colors=[tr.color], radii=0.03))
        for name, v in errs.items():
            logger.rec.log(f"metrics/{variant}/{name}", rr.Scalars(float(v[i])))
    logger.rec.flush()
    return len(steps)


# ---------------------------------------------------------------------------- replay

@dataclass(frozen=True)
class ReplayResult:
    """What :func:`log_results_dir` logged: run index, steps per variant, the ``.rrd`` written (if any)."""

    run: int
    steps: Mapping[str, int]
    save: Path | None
    skipped: tuple[Path, ...] = ()   #: run files that could not be read


def load_results_run(path: str | Path) -> RunRecord:
    """One saved run ``run_<k>.npz`` as a :class:`RunRecord`, validated (:func:`fejgraph.io.results.read_run`)."""
    from fejgraph.io.results import read_run

    return read_run(path)


def _find_runs(out_dir: Path, variant: str | Sequence[str] | None, run: int) -> dict[str, Path]:
    root = out_dir / "runs"
    if not root.is_dir():
        raise DataFormatError(out_dir, None, None, "no saved runs (expected runs/<variant>/run_<k>.npz)")
    if isinstance(variant, str):
        names = [variant]
    elif variant is not None:
        names = list(variant)
    else:  # the sweep's order when sweep.json says it, then the rest alphabetically
        names = sorted(p.name for p in root.iterdir() if p.is_dir())
        try:
            from fejgraph.io.results import read_json

            order = list(read_json(out_dir / "sweep.json")["config"]["montecarlo"]["variants"])
        except (DataFormatError, KeyError, TypeError):  # no order to keep: alphabetical
            order = []
        names = [v for v in order if v in names] + [v for v in names if v not in order]
    found = {v: root / v / f"run_{run}.npz" for v in names if (root / v / f"run_{run}.npz").is_file()}
    if not found:
        have = sorted(p.relative_to(root).as_posix() for p in root.glob("*/run_*.npz"))[:8]
        raise DataFormatError(out_dir, None, None, f"no run_{run}.npz for variant(s) {', '.join(names) or '(none)'}; "
                              f"found {', '.join(have) or 'nothing'}")
    return found


def log_results_dir(out_dir: str | Path, variant: str | Sequence[str] | None = None, run: int = 0,
                    save: str | Path | None = None, *, recording=None,
                    options: RerunOptions = RerunOptions()) -> ReplayResult:
    """Replay run ``run`` of every variant (or ``variant``) saved in ``out_dir`` into one recording.

    Writes ``save`` (an ``.rrd`` file) if given, else logs to ``recording`` if given, else spawns a
    viewer. Per step: truth and estimated trajectories, the latest pose's position ellipsoid and
    the NEES / error / step-time series. A run file that cannot be read is left out with a
    warning naming it (``ReplayResult.skipped``). Raises :class:`fejgraph.errors.DataFormatError`
    if the run is not there, or no file of it can be read.
    """
    import warnings

    out_dir = Path(out_dir)
    files = _find_runs(out_dir, variant, int(run))
    records, bad = {}, []
    for v, p in files.items():
        try:
            records[v] = load_results_run(p)
        except DataFormatError as exc:
            bad.append(exc)
    if not records:
        raise DataFormatError(out_dir, None, None, f"no readable run_{run}.npz: " + "; ".join(map(str, bad)))
    for exc in bad:
        warnings.warn(f"{exc}; left out", stacklevel=2)
    skipped = [exc.path for exc in bad]
    rec = recording if recording is not None else open_recording(save, spawn=save is None,
                                                                 recording_id=f"{out_dir.name}-run{run}")
    log = RerunLogger(rec, options)
    n = max(len(r) for r in records.values())
    for k in range(n):  # step-major, so that a viewer watching live sees the variants side by side
        for v, r in records.items():
            if k < len(r):
                log.log_step(v, k, r.t[k], r.T_true[k], r.T_est[k], r.P[k], r.step_ms[k])
    if recording is None:
        log.close()
    else:
        rec.flush()
    return ReplayResult(int(run), {v: log.steps_logged(v) for v in records}, Path(save) if save is not None else None,
                        tuple(skipped))
