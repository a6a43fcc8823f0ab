"""Consistency and accuracy metrics of pose estimates (NEES, ANEES, RMSE), batched in numpy.

Conventions (DESIGN.md, "Metrics and conventions"):

- Pose error in GTSAM's Pose3 chart, right (body-frame) perturbation, order ``[rot, trans]``::

      xi = Log(T_est^-1 T_true) = T_est.localCoordinates(T_true),   T_true = T_est Exp(xi)

  with ``P`` the 6x6 covariance the estimator reports for the same pose in the same chart
  at ``T_est``. ``xi = [w, v]``: ``w`` the rotation error (body frame), ``v`` the
  translation coordinate of the SE(3) logarithm (body frame).
- NEES (6 dof): ``e = xi^T P^-1 xi``; for a consistent estimator ``e ~ chi2(6)``.
- Orientation NEES (3 dof): ``e_R = w^T P_ww^-1 w``, ``P_ww = P[:3, :3]``.
- Position NEES (3 dof), world frame: ``e_p = dp^T (R_est P_vv R_est^T)^-1 dp`` with the
  *exact* world-frame position difference ``dp = p_true - p_est`` and ``P_vv = P[3:, 3:]``.
  Since ``p_true - p_est = R_est V(w) v = R_est v + O(|w| |v|)`` (``V`` the left Jacobian
  of SO(3)), ``R_est P_vv R_est^T`` is ``dp``'s covariance to first order. Using
  ``dp = R_est v`` instead would give exactly ``v^T P_vv^-1 v``; the two differ at second
  order only. We use the true position difference because it is what the papers (and
  the position RMSE) measure.
- Monte-Carlo averages over ``M`` runs per time step ``k``: ``NEES_k = (1/M) sum_j e_jk``;
  ANEES = ``(1/K) sum_k NEES_k``. ``M * NEES_k ~ chi2(M * dof)`` for a consistent
  estimator, hence the band of :func:`chi2_band`.
- RMSE per time step: ``sqrt((1/M) sum_j |w_jk|^2)`` (orientation, reported in degrees;
  ``|w|`` is the rotation angle of ``R_est^T R_true``) and ``sqrt((1/M) sum_j |dp_jk|^2)``
  (position, metres); over the whole sequence the mean runs over all ``j`` and ``k``.

No file I/O and no plotting here (core layer).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from custom_factors.lie import se3_inv, se3_log, so3_log  # noqa: F401 (so3_log, se3_log: re-exported)

__all__ = [
    "RunRecord",
    "so3_log",
    "se3_log",
    "pose_errors",
    "nees",
    "nees_rot",
    "nees_pos_world",
    "chi2_band",
    "summarize_runs",
]


@dataclass
class RunRecord:
    """The latest-pose history of one estimator variant in one run.

    Attributes:
        t: (n,) time stamps [s].
        T_true: (n, 4, 4) true poses ``T_world_body``.
        T_est: (n, 4, 4) estimated poses ``T_world_body``.
        P: (n, 6, 6) covariance of the estimate in GTSAM's Pose3 chart at ``T_est``,
            order ``[rot, trans]``.
        step_ms: (n,) wall time of optimization plus marginalization per step [ms].
        run_index: Monte-Carlo run index ``k`` (None when not from a sweep).
        map_seed: seed of the map (landmarks, trajectory) of this run.
        noise_seed: seed of the measurement noise of this run.
        extras: further per-run arrays (diagnostics such as rejected-measurement counts);
            the sweep stores them as ``extra_<name>`` in the run's npz file.
    """

    t: np.ndarray
    T_true: np.ndarray
    T_est: np.ndarray
    P: np.ndarray
    step_ms: np.ndarray
    run_index: int | None = None
    map_seed: int | None = None
    noise_seed: int | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        self.T_true = np.asarray(self.T_true, dtype=float)
        self.T_est = np.asarray(self.T_est, dtype=float)
        self.P = np.asarray(self.P, dtype=float)
        self.step_ms = np.asarray(self.step_ms, dtype=float).reshape(-1)
        n = self.t.shape[0]
        expected = {"T_true": (n, 4, 4), "T_est": (n, 4, 4), "P": (n, 6, 6), "step_ms": (n,)}
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"RunRecord.{name} has shape {got}, expected {shape} (n = len(t) = {n})")

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def truncated(self, n: int) -> "RunRecord":
        """The first ``n`` steps of this record."""
        return RunRecord(self.t[:n], self.T_true[:n], self.T_est[:n], self.P[:n], self.step_ms[:n],
                         self.run_index, self.map_seed, self.noise_seed, dict(self.extras))


# ---------------------------------------------------------------------------- errors and NEES

def pose_errors(T_est: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """Pose errors ``xi = Log(T_est^-1 T_true)`` (= ``T_est.localCoordinates(T_true)``).

    Args:
        T_est: (..., 4, 4) estimated poses ``T_world_body``.
        T_true: (..., 4, 4) true poses ``T_world_body``.
    Returns:
        (..., 6) errors ``[w, v]`` in the body chart of ``T_est``.
    """
    T_est, T_true = np.asarray(T_est, dtype=float), np.asarray(T_true, dtype=float)
    return se3_log(se3_inv(T_est) @ T_true)


def _quad(x: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``x^T S^-1 x`` batched over leading axes, by a linear solve (no explicit inverse).

    A singular ``S`` gives ``inf`` for that element (the others are unaffected), so one bad
    covariance in a long Monte-Carlo sweep shows up in the result instead of aborting it.
    """
    x = np.broadcast_to(x, np.broadcast_shapes(x.shape, S.shape[:-1]))
    try:
        sol = np.linalg.solve(S, x[..., None])[..., 0]
    except np.linalg.LinAlgError:
        flat_x, flat_S = x.reshape(-1, x.shape[-1]), S.reshape(-1, *S.shape[-2:])
        out = np.empty(len(flat_x))
        for i, (xi, Si) in enumerate(zip(flat_x, flat_S)):
            try:
                out[i] = xi @ np.linalg.solve(Si, xi)
            except np.linalg.LinAlgError:
                out[i] = np.inf
        return out.reshape(x.shape[:-1])
    return np.einsum("...i,...i->...", x, sol)


def nees(xi: np.ndarray, P: np.ndarray) -> np.ndarray:
    """NEES ``xi^T P^-1 xi`` of (..., d) errors with (..., d, d) covariances; ``~ chi2(d)``."""
    return _quad(np.asarray(xi, dtype=float), np.asarray(P, dtype=float))


def nees_rot(xi: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Orientation NEES ``w^T P_ww^-1 w`` (3 dof) from the rotation block ``P[:3, :3]``."""
    xi, P = np.asarray(xi, dtype=float), np.asarray(P, dtype=float)
    return _quad(xi[..., :3], P[..., :3, :3])


def nees_pos_world(T_est: np.ndarray, T_true: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Position NEES in the world frame (3 dof).

    ``dp = p_true - p_est`` (exact world-frame difference), covariance to first order
    ``R_est P_vv R_est^T`` with ``P_vv = P[3:, 3:]`` (translation block in GTSAM's body
    chart): ``e_p = dp^T (R_est P_vv R_est^T)^-1 dp``. See the module docstring.
    """
    T_est, T_true, P = (np.asarray(a, dtype=float) for a in (T_est, T_true, P))
    R = T_est[..., :3, :3]
    dp = T_true[..., :3, 3] - T_est[..., :3, 3]
    S = R @ P[..., 3:, 3:] @ np.swapaxes(R, -1, -2)
    return _quad(dp, S)


def chi2_band(dof: int, n_runs: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the run-averaged NEES of a consistent estimator.

    ``M * mean_j(e_j) ~ chi2(M * dof)`` for ``M = n_runs`` independent runs, so the band is
    ``[chi2.ppf((1 - level)/2, M dof) / M, chi2.ppf((1 + level)/2, M dof) / M]``.
    """
    if dof < 1 or n_runs < 1:
        raise ValueError(f"chi2_band needs dof >= 1 and n_runs >= 1, got dof={dof}, n_runs={n_runs}")
    df = dof * n_runs
    lo = stats.chi2.ppf(0.5 * (1.0 - level), df) / n_runs
    hi = stats.chi2.ppf(0.5 * (1.0 + level), df) / n_runs
    return float(lo), float(hi)


# ---------------------------------------------------------------------------- Monte-Carlo summary

def summarize_runs(records: list[RunRecord], level: float = 0.95) -> dict:
    """Monte-Carlo summary of one variant over ``M`` runs.

    Runs of unequal length are truncated to the shortest (``K`` steps); the result says so
    in ``"truncated"`` and lists the original ``"lengths"``.

    Returns a dict with
      - per-time-step arrays (length ``K``): ``"t"`` (of the first run), ``"nees_t"``,
        ``"nees_rot_t"``, ``"nees_pos_t"`` (run averages), ``"rmse_rot_deg_t"``,
        ``"rmse_pos_m_t"``;
      - scalars: ``"anees"``, ``"anees_rot"``, ``"anees_pos"`` (time averages of the run
        averages), ``"rmse_rot_deg"``, ``"rmse_pos_m"`` (over all runs and steps),
        ``"step_ms_median"``, ``"step_ms_p95"`` (over all steps of all runs),
        ``"n_runs"``, ``"n_steps"``, ``"lengths"``, ``"truncated"``, ``"note"``;
      - ``"band"``: ``{"nees": (lo, hi), "nees_rot": ..., "nees_pos": ...}`` at ``level``
        (:func:`chi2_band` with ``M`` runs).
    """
    if not records:
        raise ValueError("summarize_runs needs at least one RunRecord")
    lengths = [len(r) for r in records]
    K = min(lengths)
    if K == 0:
        raise ValueError(f"summarize_runs: a run has no steps (lengths {lengths})")
    truncated = any(n != K for n in lengths)
    M = len(records)
    T_est = np.stack([r.T_est[:K] for r in records])   # (M, K, 4, 4)
    T_true = np.stack([r.T_true[:K] for r in records])
    P = np.stack([r.P[:K] for r in records])           # (M, K, 6, 6)
    step_ms = np.concatenate([r.step_ms[:K] for r in records])

    xi = pose_errors(T_est, T_true)                     # (M, K, 6)
    e = nees(xi, P)
    e_rot = nees_rot(xi, P)
    e_pos = nees_pos_world(T_est, T_true, P)
    ang2 = np.sum(xi[..., :3] ** 2, axis=-1)            # rotation angle^2 [rad^2]
    dp2 = np.sum((T_true[..., :3, 3] - T_est[..., :3, 3]) ** 2, axis=-1)

    nees_t, nees_rot_t, nees_pos_t = e.mean(0), e_rot.mean(0), e_pos.mean(0)
    spurious = _spurious_summary(records)
    note = (f"{M} runs; truncated to the shortest run ({K} steps; lengths {sorted(set(lengths))})"
            if truncated else f"{M} runs of {K} steps")
    return {
        "t": records[0].t[:K].copy(),
        "nees_t": nees_t,
        "nees_rot_t": nees_rot_t,
        "nees_pos_t": nees_pos_t,
        "rmse_rot_deg_t": np.degrees(np.sqrt(ang2.mean(0))),
        "rmse_pos_m_t": np.sqrt(dp2.mean(0)),
        "anees": float(nees_t.mean()),
        "anees_rot": float(nees_rot_t.mean()),
        "anees_pos": float(nees_pos_t.mean()),
        "rmse_rot_deg": float(np.degrees(np.sqrt(ang2.mean()))),
        "rmse_pos_m": float(np.sqrt(dp2.mean())),
        "step_ms_median": float(np.median(step_ms)),
        "step_ms_p95": float(np.percentile(step_ms, 95)),
        "n_runs": M,
        "n_steps": K,
        "lengths": lengths,
        "truncated": truncated,
        "note": note,
        "band": {"nees": chi2_band(6, M, level), "nees_rot": chi2_band(3, M, level),
                 "nees_pos": chi2_band(3, M, level), "level": level},
        **spurious,
    }


#: per-run extras that hold the observability monitor's record (fejgraph.observability)
SPURIOUS_EXTRAS = ("spurious_information", "backend_spurious_information")


def _spurious_summary(records) -> dict:
    """``spurious_info_median`` (median over runs of each run's median injected information) and
    ``spurious_info_max`` (over all marginalizations of all runs), when every run has the record."""
    per_run = []
    for r in records:
        x = next((r.extras[n] for n in SPURIOUS_EXTRAS if n in r.extras), None)
        if x is None:
            return {}
        x = np.asarray(x, float)
        per_run.append(x[np.isfinite(x)])
    if not any(len(x) for x in per_run):
        return {}
    return {"spurious_info_median": float(np.median([np.median(x) for x in per_run if len(x)])),
            "spurious_info_max": float(max(x.max() for x in per_run if len(x)))}
