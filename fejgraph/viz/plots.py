"""Figures in the papers' style, two-tier like GTSAM's plotting helpers.

``plot_*_on_axes(ax, ...)`` draws into given matplotlib axes; ``figure_*(path, ...)`` builds
a whole figure, writes it as PNG and returns the ``Figure``. Figures are made with
``matplotlib.figure.Figure`` directly (no pyplot, no global state), so they work on any
backend, headless, in threads and in worker processes.

Inputs are the per-variant summaries of :func:`fejgraph.metrics.summarize_runs`
(``{"t", "nees_t", "rmse_rot_deg_t", "rmse_pos_m_t", "n_runs", ...}``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from fejgraph.metrics import chi2_band

__all__ = [
    "variant_style",
    "coinciding_lines",
    "plot_nees_on_axes",
    "plot_series_on_axes",
    "figure_consistency",
    "figure_nees_components",
    "plot_trajectories_top_side",
    "figure_trajectories",
    "plot_grouped_bars_on_axes",
    "figure_grouped_bars",
]

# Colour-blind-safe (Okabe-Ito), with line styles so that print in grey still separates them.
_PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#F0E442"]
_KNOWN = {"batch": ("#000000", "-"), "fej": ("#0072B2", "-"), "standard": ("#D55E00", "--"),
          "fixed": ("#009E73", "-."), "lock-batch": ("#CC79A7", ":"), "lock-incremental": ("#E69F00", ":")}
_STYLES = ["-", "--", "-.", ":"]
_RC = {"font.size": 10, "axes.labelsize": 10, "axes.titlesize": 10, "legend.fontsize": 9,
       "lines.linewidth": 1.6, "axes.grid": True, "grid.alpha": 0.3}


#: Draw order: the references first (under), then the solid estimator lines, the dashed ones on top
#: (a dashed line over a solid one leaves both visible where they meet); unknown names after these.
_DRAW_FIRST = ("batch", "lock-batch", "lock-incremental", "fej", "fixed", "standard")
#: Two lines coincide (one would hide the other) when every point differs by at most this
#: fraction of the larger magnitude, plus the same fraction of the larger line's peak.
OVERLAP_RTOL = 0.02


def variant_style(name: str, index: int = 0) -> dict:
    """Fixed colour and line style of a variant, the same in every figure (a note after the name,
    as in ``"standard (until failure)"``, keeps the variant's style)."""
    color, ls = _KNOWN.get(name.lower().split(" (")[0],
                           (_PALETTE[index % len(_PALETTE)], _STYLES[index % len(_STYLES)]))
    return {"color": color, "linestyle": ls}


def _draw_rank(name: str) -> int:
    n = name.lower().split("/")[0].split(" (")[0]  # "fej/keep", "standard (until failure)": the variant
    return _DRAW_FIRST.index(n) if n in _DRAW_FIRST else len(_DRAW_FIRST)


def _same_line(xa, ya, xb, yb, rtol: float) -> bool:
    """Series over the same x: ``|ya - yb| <= rtol (max(|ya|, |yb|) + peak)`` everywhere; curves
    (x differs, e.g. a trajectory's top view): point distances within ``rtol`` of the curve's extent."""
    xa, ya, xb, yb = (np.asarray(v, dtype=float) for v in (xa, ya, xb, yb))
    if ya.shape != yb.shape or xa.shape != xb.shape or ya.size == 0:
        return False
    fa, fb = np.isfinite(xa) & np.isfinite(ya), np.isfinite(xb) & np.isfinite(yb)
    if not np.array_equal(fa, fb) or not fa.any():
        return False
    xa, ya, xb, yb = xa[fa], ya[fa], xb[fb], yb[fb]
    if np.allclose(xa, xb):
        scale = np.maximum(np.abs(ya), np.abs(yb))
        return bool(np.all(np.abs(ya - yb) <= rtol * (scale + np.max(scale))))
    extent = max(np.ptp(xa), np.ptp(ya), np.ptp(xb), np.ptp(yb))
    return bool(np.all(np.hypot(xa - xb, ya - yb) <= rtol * extent))


def coinciding_lines(lines: Mapping[str, tuple[np.ndarray, np.ndarray]],
                     rtol: float = OVERLAP_RTOL) -> dict[str, str]:
    """``{name: other}`` for every line that coincides with (lies on) an ``other`` drawn before it.

    ``lines = {variant: (x, y)}``; lines are compared in draw order (references first, see
    :data:`_DRAW_FIRST`); each coinciding line is mapped to the first line of its group.
    """
    order = sorted(lines, key=_draw_rank)
    out: dict[str, str] = {}
    for i, name in enumerate(order):
        for base in order[:i]:
            if base not in out and _same_line(*lines[base], *lines[name], rtol):
                out[name] = base
                break
    return out


def _plot_variant_lines(ax, lines: Mapping[str, tuple[np.ndarray, np.ndarray]], lw: float | None = None,
                        note_in_axes: bool = False) -> dict[str, str]:
    """One line per variant, every one visible: references drawn first (under); a line that
    coincides with one drawn before it (:func:`coinciding_lines`) goes on top, thinner, with
    markers, over a wide copy of the line it covers (an outline), and its legend label says so
    (``note_in_axes``: also a note in the axes, for panels without a legend). Returns the overlaps."""
    import matplotlib

    base_lw = float(lw if lw is not None else matplotlib.rcParams["lines.linewidth"])
    names = list(lines)
    same = coinciding_lines(lines)
    under = set(same.values())
    for z, name in enumerate(sorted(names, key=_draw_rank)):
        x, y = (np.asarray(v, dtype=float) for v in lines[name])
        style = variant_style(name, names.index(name))
        label = name.upper() + (f" (on {same[name].upper()})" if name in same else "")
        if name in under:
            ax.plot(x, y, lw=2.8 * base_lw, zorder=2 + z, label=label, **style)
        elif name in same:
            ax.plot(x, y, lw=0.9 * base_lw, zorder=2 + z, label=label, marker="o", markersize=3.5,
                    markevery=max(len(x) // 12, 1), markerfacecolor="white", **style)
        else:
            ax.plot(x, y, lw=base_lw, zorder=2 + z, label=label, **style)
    if note_in_axes and same:
        ax.text(0.99, 0.97, "; ".join(f"{a.upper()} lies on {b.upper()}" for a, b in same.items()),
                transform=ax.transAxes, ha="right", va="top", fontsize=8, color="0.25", zorder=20,
                bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.8", "alpha": 0.85})
    return same


def _legend_in_names_order(ax, names: Sequence[str], **kw) -> None:
    """The legend with the variants in the caller's order (the drawing order differs), then the rest."""
    handles, labels = ax.get_legend_handles_labels()
    key = {n.upper(): i for i, n in enumerate(names)}
    pairs = sorted(zip(handles, labels), key=lambda hl: key.get(hl[1].split(" (")[0].upper(), len(key)))
    ax.legend([h for h, _ in pairs], [lab for _, lab in pairs], **kw)


def _print_style(fn):
    """Run a ``figure_*`` function under the print-readable rc settings (fonts, line widths, grid)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        import matplotlib

        with matplotlib.rc_context(_RC):
            return fn(*args, **kwargs)

    return wrapper


def _new_figure(nrows: int, ncols: int, size: tuple[float, float], **kw) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.subplots(nrows, ncols, squeeze=False, **kw)


def _save(fig: Figure, path: str | Path, dpi: int = 150) -> Figure:
    from fejgraph.io.results import save_figure

    save_figure(fig, path, dpi=dpi)
    return fig


def _wants_log(series: Sequence[np.ndarray], ratio: float = 30.0) -> bool:
    """Log scale when the variants' median levels spread over more than ``ratio``."""
    med = [float(np.nanmedian(s)) for s in series if np.size(s) and np.nanmedian(s) > 0]
    return len(med) > 0 and max(med) / min(med) > ratio


def plot_nees_on_axes(ax, t: Mapping[str, np.ndarray] | np.ndarray, nees_by_variant: Mapping[str, np.ndarray],
                      dof: int, n_runs: int | None, level: float = 0.95, log: bool | None = None,
                      ylabel: str | None = None, legend: bool = True, legend_above: bool = False) -> None:
    """Average NEES over time, one line per variant, the dof line and the chi-square band.

    The band is ``chi2_band(dof, n_runs, level)``: where a consistent estimator's run-averaged
    NEES falls with probability ``level``. ``t`` is one time axis or one per variant.
    ``log=None`` picks a log scale when the variants differ by more than 30x.
    ``legend_above`` puts the legend in a row above the axes, clear of the curves.
    """
    _plot_variant_lines(ax, {name: (t[name] if isinstance(t, Mapping) else t, e)
                             for name, e in nees_by_variant.items()}, note_in_axes=not legend)
    ax.axhline(dof, color="0.3", lw=1.0, ls=(0, (1, 1)), label=f"dof = {dof}")
    if n_runs:
        lo, hi = chi2_band(dof, n_runs, level)
        ax.axhspan(lo, hi, color="0.6", alpha=0.25, lw=0,
                   label=f"{level:.0%} $\\chi^2$ band ({n_runs} runs)")
    if log if log is not None else _wants_log(list(nees_by_variant.values())):
        ax.set_yscale("log")
    ax.set_ylabel(ylabel or f"average NEES ({dof} dof)")
    if legend and legend_above:
        long_label = max((len(label) for label in ax.get_legend_handles_labels()[1]), default=0) > 14
        _legend_in_names_order(ax, list(nees_by_variant), loc="lower left", bbox_to_anchor=(0.0, 1.02, 1.0, 0.1),
                               mode="expand", ncol=3 if long_label else 4, frameon=False, borderaxespad=0.0)
    elif legend:
        _legend_in_names_order(ax, list(nees_by_variant), loc="best", ncol=2, framealpha=0.85)


def plot_series_on_axes(ax, t: Mapping[str, np.ndarray] | np.ndarray, series_by_variant: Mapping[str, np.ndarray],
                        ylabel: str, log: bool = False, legend: bool = False) -> None:
    """One line per variant (e.g. RMS attitude error [deg] over time); coinciding lines stay
    visible and are named in the legend, or without a legend in a note in the axes."""
    _plot_variant_lines(ax, {name: (t[name] if isinstance(t, Mapping) else t, y)
                             for name, y in series_by_variant.items()}, note_in_axes=not legend)
    if log:
        ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    if legend:
        _legend_in_names_order(ax, list(series_by_variant), loc="best", framealpha=0.85)


def _band_runs(summaries: Mapping[str, dict]) -> int:
    """Run count for the band: the smallest over variants (the widest band), so none is flattered."""
    return min(int(s["n_runs"]) for s in summaries.values())


@_print_style
def figure_consistency(path: str | Path, summaries: Mapping[str, dict], title: str | None = None,
                       level: float = 0.95, log: bool | None = None) -> Figure:
    """The VO paper's Fig. 2/3: average pose NEES (6 dof) with the chi-square band, RMS attitude
    error [deg] and RMS position error [m] over time, one line per variant; written to ``path``."""
    summaries = {k: v for k, v in summaries.items() if v is not None}
    fig, axes = _new_figure(3, 1, (6.5, 7.5), sharex=True)
    t = {k: s["t"] for k, s in summaries.items()}
    plot_nees_on_axes(axes[0, 0], t, {k: s["nees_t"] for k, s in summaries.items()}, 6,
                      _band_runs(summaries), level, log, ylabel="average NEES (6 dof)", legend_above=True)
    plot_series_on_axes(axes[1, 0], t, {k: s["rmse_rot_deg_t"] for k, s in summaries.items()},
                        "RMS attitude error [deg]")
    plot_series_on_axes(axes[2, 0], t, {k: s["rmse_pos_m_t"] for k, s in summaries.items()},
                        "RMS position error [m]")
    axes[2, 0].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


@_print_style
def figure_nees_components(path: str | Path, summaries: Mapping[str, dict], title: str | None = None,
                           level: float = 0.95, log: bool | None = None) -> Figure:
    """Orientation NEES and world-frame position NEES (3 dof each) over time, with their bands."""
    summaries = {k: v for k, v in summaries.items() if v is not None}
    fig, axes = _new_figure(2, 1, (6.5, 5.5), sharex=True)
    t = {k: s["t"] for k, s in summaries.items()}
    n = _band_runs(summaries)
    plot_nees_on_axes(axes[0, 0], t, {k: s["nees_rot_t"] for k, s in summaries.items()}, 3, n, level, log,
                      ylabel="orientation NEES (3 dof)", legend_above=True)
    plot_nees_on_axes(axes[1, 0], t, {k: s["nees_pos_t"] for k, s in summaries.items()}, 3, n, level, log,
                      ylabel="position NEES (3 dof)", legend=False)
    axes[1, 0].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_trajectories_top_side(ax_top, ax_side, T_true: np.ndarray, estimates: Mapping[str, np.ndarray],
                               landmarks: np.ndarray | None = None, legend: bool = True) -> None:
    """Top (x-y) and side (x-z) views of the true and estimated trajectories.

    Args:
        T_true: (n, 4, 4) true poses ``T_world_body`` (or (n, 3) positions).
        estimates: ``{variant: (m, 4, 4) poses or (m, 3) positions}`` in the world frame.
        landmarks: optional (L, 3) world points, drawn faintly.
    """
    def pos(T):
        T = np.asarray(T, dtype=float)
        return T[:, :3, 3] if T.ndim == 3 else T

    p_true = pos(T_true)
    if landmarks is not None and len(landmarks):
        L = np.asarray(landmarks, dtype=float)
        ax_top.scatter(L[:, 0], L[:, 1], s=2, c="0.75", label="landmarks", rasterized=True)
        ax_side.scatter(L[:, 0], L[:, 2], s=2, c="0.75", rasterized=True)
    for ax, j in ((ax_top, 1), (ax_side, 2)):
        ax.plot(p_true[:, 0], p_true[:, j], color="0.2", lw=2.4, alpha=0.5, label="truth", zorder=1)
        _plot_variant_lines(ax, {name: (pos(T)[:, 0], pos(T)[:, j]) for name, T in estimates.items()}, lw=1.2,
                            note_in_axes=not legend)
        ax.set_xlabel("x [m]")
        ax.set_aspect("equal", adjustable="datalim")
    ax_top.set_ylabel("y [m]")
    ax_side.set_ylabel("z [m]")
    ax_top.set_title("top view")
    ax_side.set_title("side view")
    if legend:
        _legend_in_names_order(ax_top, ["truth", *estimates], loc="best", framealpha=0.85)


@_print_style
def figure_trajectories(path: str | Path, T_true: np.ndarray, estimates: Mapping[str, np.ndarray],
                        landmarks: np.ndarray | None = None, title: str | None = None) -> Figure:
    """Top and side views of true vs estimated trajectories, written to ``path``."""
    fig, axes = _new_figure(1, 2, (10.0, 4.5))
    plot_trajectories_top_side(axes[0, 0], axes[0, 1], T_true, estimates, landmarks)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_grouped_bars_on_axes(ax, groups: Sequence[str], values: Mapping[str, Sequence[float]],
                              errors: Mapping[str, Sequence[float]] | None = None, ylabel: str = "",
                              log: bool = False, ref_line: float | None = None, legend: bool = True) -> None:
    """Grouped bar chart like Chen et al. Fig. 7: groups (e.g. policies) on x, one bar per series
    (e.g. FEJ on/off) with optional error bars (e.g. one standard deviation over runs);
    ``ref_line`` draws a horizontal reference (e.g. the NEES dof). NaN values leave a gap."""
    n = len(values)
    x = np.arange(len(groups))
    width = 0.8 / max(n, 1)
    hatches = ["", "//", "..", "xx", "\\\\", "++"]
    for i, (name, vals) in enumerate(values.items()):
        off = (i - (n - 1) / 2) * width
        err = None if errors is None or name not in errors else np.asarray(errors[name], dtype=float)
        ax.bar(x + off, np.asarray(vals, dtype=float), width * 0.95, yerr=err, capsize=3, label=name,
               color=_PALETTE[i % len(_PALETTE)], edgecolor="black", linewidth=0.6,
               hatch=hatches[i % len(hatches)], error_kw={"elinewidth": 1.0})
    if ref_line is not None:
        ax.axhline(ref_line, color="0.3", lw=1.0, ls="--")
    ax.set_xticks(x, list(groups))
    if log:
        from matplotlib.ticker import LogFormatter

        ax.set_yscale("log")   # plain numbers (40, not 4 x 10^1) on a narrow log range
        ax.yaxis.set_major_formatter(LogFormatter())
        ax.yaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False, minor_thresholds=(2, 0.5)))
    ax.set_ylabel(ylabel)
    ax.grid(True, axis="y", alpha=0.3)
    ax.grid(False, axis="x")
    if legend:
        ax.legend(loc="best", framealpha=0.85)


@_print_style
def figure_grouped_bars(path: str | Path, groups: Sequence[str], panels: Mapping[str, Mapping[str, Sequence[float]]],
                        errors: Mapping[str, Mapping[str, Sequence[float]]] | None = None,
                        log: Mapping[str, bool] | None = None, ref_lines: Mapping[str, float] | None = None,
                        title: str | None = None) -> Figure:
    """Side-by-side grouped bar panels, ``panels = {ylabel: {series: values per group}}``
    (e.g. ``{"ANEES": {...}, "RMSE position [m]": {...}}``), written to ``path``."""
    fig, axes = _new_figure(1, len(panels), (4.2 * len(panels), 3.8))
    for j, (ylabel, vals) in enumerate(panels.items()):
        plot_grouped_bars_on_axes(axes[0, j], groups, vals, (errors or {}).get(ylabel), ylabel,
                                  (log or {}).get(ylabel, False), (ref_lines or {}).get(ylabel), legend=j == 0)
    if title:
        fig.suptitle(title)
    return _save(fig, path)
