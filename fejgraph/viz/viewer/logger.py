"""The logger: steps of one or more estimator variants, and a smoother's window, into one recording.

Entity paths and time lines: :mod:`fejgraph.viz.viewer`. Position covariance in the world frame:
with GTSAM's chart ``T = T_est Exp([w, v])`` the position is ``p_est + R_est v`` to first order, so
``S = R_est P_vv R_est^T`` (``P_vv = P[3:, 3:]``); the ellipsoid's half-axes are ``sigma sqrt(eig(S))``
along the eigenvectors. A marginalized state leaves the smoother; it is shown at the last estimate
the logger saw, i.e. that of the step before it was marginalized.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Sequence

import numpy as np

from fejgraph.errors import key_name
from fejgraph.metrics import chi2_band, nees, nees_pos_world, nees_rot, pose_errors
from fejgraph.viz.viewer.recording import hex_to_rgb, require_rerun

__all__ = ["StateClass", "RerunOptions", "RerunLogger"]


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
        self.rr = require_rerun()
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

            color = hex_to_rgb(variant_style(variant, len(self._tracks))["color"])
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
        """Window, first estimates, marginalized clones and landmarks of a :class:`fejgraph.engine.Smoother`.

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
        if getattr(getattr(smoother, "variant", None), "uses_fej", True):  # STANDARD / FIXED / BATCH record no first estimates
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


def _window_states(smoother) -> dict:
    """``key -> (kind, value, first estimate or None)`` of the poses (4x4) and 3-vectors of a
    :class:`fejgraph.engine.Smoother`'s window: its values and first estimates."""
    from custom_factors.values import value_type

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
