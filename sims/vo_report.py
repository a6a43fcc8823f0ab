"""The VO room study's report (:mod:`sims.vo_experiment`): ``summary.json``, ``summary.md``, ``summary.csv`` and
the figures, from a results folder's saved runs only (nothing is rerun; what ``fejgraph report DIR`` calls)."""
from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Mapping, Sequence

from fejgraph.errors import DataFormatError
from fejgraph.io.results import write_text
from fejgraph.metrics import chi2_band, summarize_runs
from sims.montecarlo import load_partials, load_runs, saved_config, summarize_dir, write_summary

__all__ = ["FIGURES", "format_table", "write_vo_report"]

FIGURES = ("consistency.png", "nees_components.png", "trajectories.png")

# (summary key, column title, markdown/text title)
_COLUMNS = [
    ("anees", "ANEES"), ("anees_rot", "ANEES rot"), ("anees_pos", "ANEES pos"),
    ("rmse_rot_deg", "RMSE rot [deg]"), ("rmse_pos_m", "RMSE pos [m]"),
    ("step_ms_median", "step ms median"), ("step_ms_p95", "step ms p95"),
    ("runs_ok", "runs ok"), ("runs_failed", "runs failed"),
]


def _fmt(x) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, int):
        return str(x)
    return f"{x:.0f}" if abs(x) >= 1e4 else f"{x:.4g}"


def _ordered(summary: Mapping) -> list[str]:
    first = [v for v in summary.get("config", {}).get("variants", []) if v in summary["variants"]]
    return first + sorted(v for v in summary["variants"] if v not in first)


def format_table(summary: Mapping, fmt: str = "text") -> str:
    """The summary's per-variant table: ``fmt="text"`` (aligned, for a terminal), ``"markdown"`` or ``"csv"``.

    Columns: variant, ANEES (6 dof), ANEES rot/pos (3 dof), RMSE rot [deg] / pos [m], step time
    median / p95 [ms], runs ok / failed. Missing values print as ``n/a`` (empty in CSV).
    """
    header = ["variant"] + [title for _, title in _COLUMNS]
    names = _ordered(summary)
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["variant"] + [key for key, _ in _COLUMNS])
        for v in names:
            w.writerow([v] + ["" if summary["variants"][v][k] is None else repr(summary["variants"][v][k])
                              for k, _ in _COLUMNS])
        return buf.getvalue()
    rows = [[v] + [_fmt(summary["variants"][v][k]) for k, _ in _COLUMNS] for v in names]
    if fmt == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * len(_COLUMNS)) + "|"]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"
    if fmt != "text":
        raise ValueError(f"format_table: fmt must be 'text', 'markdown' or 'csv', got {fmt!r}")
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    line = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([line(header), "  ".join("-" * w for w in widths)] + [line(r) for r in rows]) + "\n"


def _title(cfg: Mapping, n_runs: int) -> str:
    cam = cfg.get("camera", "?")
    return (f"{cam} VO room: {n_runs} run{'s' if n_runs != 1 else ''} of {_fmt(cfg.get('duration_s'))} s, "
            f"window {cfg.get('window', '?')}")


def _markdown(summary: Mapping, figures: Sequence[str]) -> str:
    cfg = summary.get("config", {})
    mc = cfg.get("montecarlo", {})
    n_ok = [e["runs_ok"] for e in summary["variants"].values() if e["runs_ok"]]
    out = [f"# {_title(cfg, mc.get('n_runs', max(n_ok, default=0)))}", ""]
    out.append(f"Base seed {mc.get('seed', '?')}; BATCH back end: {cfg.get('batch_backend', '?')}. "
               "NEES of the latest pose in GTSAM's Pose3 chart (6 dof), orientation (3) and world position (3), "
               "averaged over runs, then over time; RMSE over runs and steps; step time = optimization plus "
               "marginalization.")
    if n_ok:
        lo, hi = chi2_band(6, min(n_ok), 0.95)
        out.append(f"95 % chi-square band of the run-averaged 6-dof NEES for {min(n_ok)} "
                   f"run{'s' if min(n_ok) != 1 else ''}: "
                   f"[{lo:.2f}, {hi:.2f}] (a consistent estimator's NEES averages 6).")
    out += ["", format_table(summary, "markdown")]
    notes = []
    for v in _ordered(summary):
        d = summary.get("details", {}).get(v, {})
        if d.get("truncated"):
            notes.append(f"- {v}: {d.get('note')}")
        for f in d.get("failures", []):
            notes.append(f"- {v}, run {f.get('run_index')} failed ({f.get('scope')}): {f.get('error')}")
        uf = d.get("until_failure")
        if uf:
            g = lambda x: "n/a" if x is None else f"{x:.3g}"  # noqa: E731
            notes.append(f"- {v}: over the {uf['steps']} steps its {uf['runs']} failed run(s) completed before "
                         f"failing, ANEES {g(uf['anees'])} (rot {g(uf['anees_rot'])} / pos {g(uf['anees_pos'])})")
    for u in summary.get("unreadable", []):
        notes.append(f"- {u['file']} could not be read and is left out: {u['reason']}")
    mon = {v: summary.get("details", {}).get(v, {}).get("spurious_information") for v in _ordered(summary)}
    if any(mon.values()):
        notes.append("- observability monitor, information the priors gained along the unobservable directions "
                     "per marginalization (rho, fejgraph.observability; 0 = none), median / max: " +
                     "; ".join(f"{v} {m['median']:.3g} / {m['max']:.3g}" for v, m in mon.items() if m))
    if notes:
        out += ["Notes:", ""] + notes + [""]
    out += ["Figures: " + (", ".join(f"[{f}]({f})" for f in figures) or "none (no successful run)"), ""]
    m = cfg.get("machine")
    if m:
        out.append(f"Machine: {m.get('platform')}, {m.get('processor')}, {m.get('cpu_count')} CPUs; "
                   f"Python {m.get('python')}, GTSAM {m.get('gtsam')}, numpy {m.get('numpy')}.")
    return "\n".join(out).rstrip() + "\n"


def write_vo_report(out_dir: str | Path) -> dict:
    """Regenerate ``summary.json``, ``summary.md``, ``summary.csv`` and the figures from ``out_dir``'s
    saved runs only (nothing is rerun). Restricted to the sweep's variants and runs ``0..n-1`` when
    ``sweep.json`` says which; otherwise everything under ``out_dir/runs``.

    Returns the summary written to ``summary.json``. Raises :class:`fejgraph.errors.DataFormatError`
    if ``out_dir`` holds no runs or a run file is malformed.
    """
    from fejgraph.viz import figure_consistency, figure_nees_components, figure_trajectories

    out_dir = Path(out_dir)
    if not (out_dir / "runs").is_dir() or not any((out_dir / "runs").rglob("run_*")):
        raise DataFormatError(out_dir, None, None, "no saved runs (expected runs/<variant>/run_<k>.npz)")
    mc = saved_config(out_dir, []).get("montecarlo", {})  # an unreadable sweep.json: write_summary warns
    variants = mc.get("variants")
    runs = range(mc["n_runs"]) if isinstance(mc.get("n_runs"), int) else None
    summary = write_summary(out_dir, None, variants, runs)
    skip: list = []  # already reported by write_summary
    sums = {v: s for v, s in summarize_dir(out_dir, variants, runs, skip).items() if s is not None}
    figures = []
    if sums:
        order = [v for v in _ordered(summary) if v in sums]
        sums = {v: sums[v] for v in order}
        title = _title(summary.get("config", {}), min(s["n_runs"] for s in sums.values()))
        curves = dict(sums)
        for v, parts in load_partials(out_dir, variants, runs, skip).items():  # a variant that failed in every run
            parts = [p for p in parts if len(p)]
            if v not in sums and parts:  # is drawn up to its earliest failure
                curves[f"{v} (until failure, {len(parts)} runs)"] = summarize_runs(parts)
        figure_consistency(out_dir / "consistency.png", curves, title)
        figure_nees_components(out_dir / "nees_components.png", curves, title)
        figures = ["consistency.png", "nees_components.png"]
        recs = {v: {r.run_index: r for r in rs} for v, rs in load_runs(out_dir, order, runs, skip).items()}
        common = set.intersection(*(set(r) for r in recs.values())) if recs else set()
        if common:  # the first run every variant finished
            k0 = min(common)
            first = {v: recs[v][k0] for v in order}
            n = min(len(r) for r in first.values())
            figure_trajectories(out_dir / "trajectories.png", first[order[0]].T_true[:n],
                                {v: r.T_est[:n] for v, r in first.items()},
                                title=f"run {k0}: truth and estimates")
            figures.append("trajectories.png")
    for stale in set(FIGURES) - set(figures):  # from an earlier report, no longer backed by runs
        (out_dir / stale).unlink(missing_ok=True)
    write_text(out_dir / "summary.csv", format_table(summary, "csv"))
    write_text(out_dir / "summary.md", _markdown(summary, figures))
    return summary
