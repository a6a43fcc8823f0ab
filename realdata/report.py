"""Evaluation and report plumbing shared by the real-data runs (EuRoC, KITTI).

- :func:`evaluate_trajectory`: ATE after the alignment the case needs (plus any others asked
  for), RPE over path-length segments, and the per-pose error series for the figures, as one
  ``summary.json`` entry. Metrics are :mod:`fejgraph.trajectory_metrics` (evo-compatible).
- A trajectory without orientation (the ``eqvio`` peer exposes positions only) is evaluated on
  positions: ``ate_rot_deg`` and the pose RPE are ``None``; ``rpe_pos`` (world-frame segment
  error after the alignment's rotation, defined below) is given for every estimate so that all
  rows of a report can be compared on it.
- Figures: trajectory top and side views against the reference, error over time, NEES over
  time; JSON writing with numpy values and NaN as ``null``; a text table.

``rpe_pos`` over segments of ``delta`` metres of reference path: for each associated pose ``i``
and the first later pose ``j`` with ``s_j - s_i >= delta`` (``s`` the reference path length),
``e_ij = || R (p_est,j - p_est,i) - (p_ref,j - p_ref,i) ||`` with ``R`` the alignment rotation;
RMSE over the segments. It needs no orientation; unlike the pose RPE it grows with the heading
error accumulated before ``i``.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fejgraph.errors import InvalidMeasurementError
from fejgraph.io.results import jsonable, save_figure, write_json
from fejgraph.io.trajectory import Trajectory
from fejgraph.trajectory_metrics import Alignment, associate, ate, rpe

__all__ = ["positions_trajectory", "rpe_positions", "evaluate_trajectory", "write_json", "jsonable",
           "figure_trajectories_vs_reference", "figure_errors_over_time", "figure_nees_over_time",
           "format_results_table"]


def positions_trajectory(t, positions) -> Trajectory:
    """A :class:`Trajectory` of positions only (identity quaternions as placeholders)."""
    t = np.asarray(t, float).reshape(-1)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    return Trajectory(t, np.asarray(positions, float).reshape(-1, 3), q)


def rpe_positions(est: Trajectory, ref: Trajectory, delta_m: float, R: np.ndarray, max_dt: float = 0.01) -> dict:
    """Position-only RPE over ``delta_m`` segments after rotating the estimate by ``R`` (module docstring)."""
    ie, ir = associate(est.stamps, ref.stamps, max_dt)
    P_r, P_e = ref.positions[ir], est.positions[ie]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P_r, axis=0), axis=1))]
    i = np.arange(len(s))
    j = np.maximum(np.searchsorted(s, s + delta_m, side="left"), i + 1)
    ok = j < len(s)
    i, j = i[ok], j[ok]
    if i.size == 0:
        return {"delta_m": float(delta_m), "trans_rmse_m": None, "n": 0}
    err = np.linalg.norm((P_e[j] - P_e[i]) @ np.asarray(R).T - (P_r[j] - P_r[i]), axis=1)
    return {"delta_m": float(delta_m), "trans_rmse_m": float(np.sqrt(np.mean(err**2))), "n": int(i.size)}


def _rpe_key(d: float) -> str:
    return f"{d:g}m"


def evaluate_trajectory(est: Trajectory, ref: Trajectory, alignment: Alignment | str,
                        extra_alignments: Sequence[Alignment | str] = (), rpe_deltas_m: Sequence[float] = (),
                        has_orientation: bool = True, max_dt: float = 0.01) -> tuple[dict, dict]:
    """``(entry, series)`` of an estimate against a reference trajectory.

    ``entry`` (JSON-ready): ``ate_pos_m``, ``ate_rot_deg`` (``None`` without orientation) and
    ``alignment`` for the primary ``alignment``; ``ate`` with ``{pos_m, rot_deg}`` per alignment
    (primary and extra); ``rpe`` ``{"<delta>m": {trans_rmse_m, rot_rmse_deg, n}}`` (pose RPE,
    ``None`` without orientation); ``rpe_pos`` (position-only, see the module docstring);
    ``n_pairs`` associated poses, ``paired_fraction`` = ``n_pairs / len(est)`` (the share of the
    estimate the metrics cover), ``est_span_s`` and ``ref_span_s`` (first and last stamp of each). ``series``: ``t`` (reference stamps of the pairs),
    ``pos_err_m``, ``rot_err_deg`` (or None), ``aligned`` (m, 3) estimated positions after the
    primary alignment, ``ref`` (m, 3) the associated reference positions, ``R``, ``t_align``.
    """
    primary = Alignment(alignment)
    res = {primary: ate(est, ref, primary, max_dt)}
    for a in extra_alignments:
        a = Alignment(a)
        if a not in res:
            res[a] = ate(est, ref, a, max_dt)
    r0 = res[primary]
    entry = {
        "ate_pos_m": r0.pos_rmse_m,
        "ate_rot_deg": r0.rot_rmse_deg if has_orientation else None,
        "alignment": primary.value,
        "ate": {a.value: {"pos_m": r.pos_rmse_m, "rot_deg": r.rot_rmse_deg if has_orientation else None}
                for a, r in res.items()},
        "rpe": {},
        "rpe_pos": {},
        "n_pairs": int(len(r0.pairs)),
        "paired_fraction": len(r0.pairs) / len(est),
        "est_span_s": [float(est.stamps[0]), float(est.stamps[-1])],
        "ref_span_s": [float(ref.stamps[0]), float(ref.stamps[-1])],
    }
    for d in rpe_deltas_m:
        key = _rpe_key(d)
        if has_orientation:
            try:
                rr = rpe(est, ref, d, max_dt)
                entry["rpe"][key] = {"trans_rmse_m": rr.trans_rmse_m, "rot_rmse_deg": rr.rot_rmse_deg,
                                     "n": int(len(rr.pairs))}
            except InvalidMeasurementError:  # path shorter than delta: no segment
                entry["rpe"][key] = None
        else:
            entry["rpe"][key] = None
        entry["rpe_pos"][key] = rpe_positions(est, ref, d, r0.R, max_dt)
    ie, ir = r0.pairs[:, 0], r0.pairs[:, 1]
    series = {"t": r0.stamps, "pos_err_m": r0.pos_errors_m,
              "rot_err_deg": r0.rot_errors_deg if has_orientation else None,
              "aligned": est.positions[ie] @ r0.R.T + r0.t, "ref": ref.positions[ir], "R": r0.R, "t_align": r0.t}
    return entry, series


# ---------------------------------------------------------------------------- JSON
# ``jsonable`` and the atomic ``write_json`` are fejgraph.io.results' (imported above).


# ---------------------------------------------------------------------------- figures
#: the matplotlib settings of every real-data figure
_STYLE = {"font.size": 10, "legend.fontsize": 8, "axes.grid": True, "grid.alpha": 0.3}


def _save(fig, path: str | Path, title: str | None) -> None:
    if title:
        fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=150)


def _figure(nrows: int, ncols: int, size):
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def figure_trajectories_vs_reference(path: str | Path, ref_positions: np.ndarray,
                                     estimates: Mapping[str, np.ndarray], reference_label: str = "reference",
                                     title: str | None = None, frame: np.ndarray | None = None,
                                     side_equal_aspect: bool = True) -> None:
    """Top (x-y) and side (x-z) views of the estimates against the reference, written to ``path``.

    ``frame``: an optional rotation applied to every position first (e.g. KITTI's camera frame to
    forward-left-up, so that the top view is the ground plane). ``side_equal_aspect=False`` lets
    the side view stretch z (a road's few metres of climb over a hundred metres stay visible).
    """
    import matplotlib

    from fejgraph.viz.plots import plot_trajectories_top_side

    Rf = np.eye(3) if frame is None else np.asarray(frame, float)
    with matplotlib.rc_context(_STYLE):
        fig, ax = _figure(1, 2, (11.0, 4.8))
        plot_trajectories_top_side(ax[0, 0], ax[0, 1], np.asarray(ref_positions, float) @ Rf.T,
                                   {k: np.asarray(v, float) @ Rf.T for k, v in estimates.items()}, legend=False)
        for line in ax[0, 0].get_lines():
            if line.get_label() == "truth":
                line.set_label(reference_label)
        ax[0, 0].legend(loc="best", framealpha=0.85)
        if not side_equal_aspect:
            ax[0, 1].set_aspect("auto")
            ax[0, 1].set_title("side view (z stretched)")
        _save(fig, path, title)


def figure_errors_over_time(path: str | Path, panels: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]],
                            title: str | None = None, log: Mapping[str, bool] | None = None) -> None:
    """One panel per ``ylabel`` with one line per estimate, ``panels = {ylabel: {name: (t, y)}}``."""
    import matplotlib

    from fejgraph.viz.plots import plot_series_on_axes

    with matplotlib.rc_context(_STYLE):
        fig, ax = _figure(len(panels), 1, (7.0, 2.4 * len(panels) + 0.6))
        for i, (ylabel, series) in enumerate(panels.items()):
            series = {k: v for k, v in series.items() if v is not None and v[1] is not None}
            plot_series_on_axes(ax[i, 0], {k: v[0] for k, v in series.items()}, {k: v[1] for k, v in series.items()},
                                ylabel, log=(log or {}).get(ylabel, False), legend=i == 0)
        ax[-1, 0].set_xlabel("time [s]")
        _save(fig, path, title)


def figure_nees_over_time(path: str | Path, t: Mapping[str, np.ndarray], nees: Mapping[str, np.ndarray],
                          dof: int = 6, title: str | None = None, ylim_bottom: float | None = None) -> None:
    """Single-run NEES over time (log scale) with the chi-square 95 % band of one run;
    ``ylim_bottom`` clips the axis (values near zero would stretch a log axis)."""
    import matplotlib

    from fejgraph.viz.plots import plot_nees_on_axes

    with matplotlib.rc_context(_STYLE):
        fig, ax = _figure(1, 1, (7.0, 3.6))
        plot_nees_on_axes(ax[0, 0], dict(t), dict(nees), dof, 1, log=True,
                          ylabel=f"NEES vs reference ({dof} dof)")
        if ylim_bottom is not None:
            ax[0, 0].set_ylim(bottom=ylim_bottom)
        ax[0, 0].set_xlabel("time [s]")
        _save(fig, path, title)


# ---------------------------------------------------------------------------- table
def _f(x, fmt: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def format_results_table(results: Mapping[str, Mapping], columns: Sequence[tuple[str, str, str]]) -> str:
    """Fixed-width table: one row per result, ``columns = [(header, key path 'a.b', format)]``."""
    def get(d, path):
        for part in path.split("."):
            if not isinstance(d, Mapping) or part not in d:
                return None
            d = d[part]
        return d

    heads = ["run"] + [c[0] for c in columns]
    rows = [[name] + [_f(get(r, c[1]), c[2]) for c in columns] for name, r in results.items()]
    w = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(heads)]
    line = lambda cells: "  ".join(c.ljust(w[0]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(cells))  # noqa: E731
    return "\n".join([line(heads)] + [line(r) for r in rows]) + "\n"
