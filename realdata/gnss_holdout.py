"""Held-out GPS as ground truth: outage schedule, the normalized innovation squared (NIS) of a withheld fix.

An *outage* withholds every GPS fix with stamp ``t`` in ``[start, start + duration)``; the
smoother never sees those fixes, so each is an independent check of the estimate it predicts.

NIS of a withheld fix ``z`` (world-frame position) against the latest pose estimate
``T = (R, p)`` and its marginal covariance ``P`` (6x6, GTSAM's Pose3 chart ``[rot, trans]``,
body-frame right perturbation ``T Exp([w, v])``, so the position is ``p + R v`` to first order)::

    e = z - p,   S = R P_vv R^T + R_gps,   NIS = e^T S^-1 e   ~ chi2(3)

(``P_vv = P[3:, 3:]``; ``R_gps`` the GPS factor's covariance). For ``N`` fixes of a consistent
estimator ``N mean(NIS) ~ chi2(3N)`` if the fixes were independent; fixes of one outage are
correlated in time (one drift), so that band is narrower than the spread to expect.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fejgraph.errors import ConfigError
from fejgraph.metrics import chi2_band

__all__ = ["Outage", "plan_outages", "withheld_mask", "position_covariance_world", "nis_position",
           "nis_summary", "outage_end_errors"]


@dataclass(frozen=True)
class Outage:
    """GPS withheld for stamps in ``[start_s, end_s)`` (seconds, the run's time line)."""

    start_s: float
    end_s: float

    def contains(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        return (t >= self.start_s) & (t < self.end_s)


def plan_outages(t_first: float, t_last: float, n: int, duration_s: float) -> list[Outage]:
    """``n`` outages of ``duration_s`` spread evenly over ``[t_first, t_last]``: outage ``k``
    (0-based) is centred at ``t_first + (k + 1) (t_last - t_first) / (n + 1)``.

    Raises :class:`ConfigError` if they would overlap or leave the span.
    """
    if n < 0 or duration_s < 0 or not np.isfinite(duration_s):
        raise ConfigError(f"outages: need n >= 0 and a finite duration >= 0, got n={n}, duration={duration_s}")
    if n == 0 or duration_s == 0:
        return []
    span = t_last - t_first
    gap = span / (n + 1)
    if duration_s >= gap:
        raise ConfigError(f"{n} outages of {duration_s:g} s do not fit apart in {span:.1f} s of GPS after the "
                          f"initialization (each needs < {gap:.1f} s)")
    centres = t_first + gap * np.arange(1, n + 1)
    return [Outage(float(c - 0.5 * duration_s), float(c + 0.5 * duration_s)) for c in centres]


def withheld_mask(t, outages) -> np.ndarray:
    """Boolean mask of the stamps ``t`` that fall in any outage."""
    t = np.asarray(t, float)
    m = np.zeros(t.shape, bool)
    for o in outages:
        m |= o.contains(t)
    return m


def position_covariance_world(R_world_body: np.ndarray, P_pose: np.ndarray) -> np.ndarray:
    """World-frame position covariance ``R P_vv R^T`` of a Pose3 marginal ``P`` (chart ``[rot, trans]``)."""
    R = np.asarray(R_world_body, float)
    S = R @ np.asarray(P_pose, float)[3:6, 3:6] @ R.T
    return 0.5 * (S + S.T)


def nis_position(z_world, p_world, R_world_body, P_pose, gps_cov) -> float:
    """``e^T (R P_vv R^T + R_gps)^-1 e`` with ``e = z - p`` (module docstring)."""
    e = np.asarray(z_world, float) - np.asarray(p_world, float)
    S = position_covariance_world(R_world_body, P_pose) + np.asarray(gps_cov, float)
    return float(e @ np.linalg.solve(S, e))


def nis_summary(nis, dof: int = 3, level: float = 0.95) -> dict:
    """Mean NIS of ``N`` finite values and the chi-square band of a mean of ``N`` independent ``chi2(dof)``."""
    x = np.asarray(nis, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "mean": None, "median": None, "band_95": None, "inside": None, "dof": dof}
    lo, hi = chi2_band(dof, int(x.size), level)
    m = float(x.mean())
    return {"n": int(x.size), "mean": m, "median": float(np.median(x)), "band_95": [lo, hi],
            "inside": bool(lo <= m <= hi), "dof": dof,
            "fraction_above_chi2_95": float(np.mean(x > chi2_band(dof, 1, 0.95)[1]))}


def outage_end_errors(t, err_m, withheld, outages) -> list[dict]:
    """Per outage: the last withheld epoch's stamp and position error, the maximum error, the count.

    An outage the run did not get through (no epoch at or after its end: the run stopped inside
    it) has ``reached_end`` False and no end error (``end_error_m`` None; ``last_error_m`` is the
    error at the last withheld epoch it did reach).
    """
    t, err_m, withheld = np.asarray(t, float), np.asarray(err_m, float), np.asarray(withheld, bool)
    out = []
    for o in outages:
        idx = np.flatnonzero(withheld & o.contains(t))
        reached = bool(t.size and t[-1] >= o.end_s)
        e = err_m[idx]
        out.append({"start_s": o.start_s, "end_s": o.end_s, "n_withheld": int(idx.size), "reached_end": reached,
                    "t_end_s": float(t[idx[-1]]) if idx.size else None,
                    "end_error_m": float(e[-1]) if idx.size and reached else None,
                    "last_error_m": float(e[-1]) if idx.size else None,
                    "max_error_m": float(np.nanmax(e)) if idx.size and np.isfinite(e).any() else None})
    return out
