"""Results folder of a GNSS/INS run (``fejgraph gnss``): runs, ``summary.json``, ``summary.md``, figures.

Layout of ``DIR``::

    summary.json        config (experiment ``gnss-kitti``, GnssConfig, outages), one entry per variant
    summary.md          the tables of summary.json
    runs/<variant>.npz  per-update arrays of :class:`~realdata.gnss_kitti.GnssRun` and its status
    trajectory.png      top view: GPS fixes (withheld ones marked), each variant's latest-pose path
    errors.png          distance of the latest position to its GPS fix over time, outages shaded
    nis.png             NIS of each withheld fix over time, chi-square bands

Per variant: ``status``; ``outages`` (end error against the last withheld fix, max error);
``nis_withheld`` (:func:`~realdata.gnss_holdout.nis_summary`); ``used_fix_residual``
(RMS per axis of ``z - p`` at the fixes the smoother used, after their update: a fix that
agrees with the IMU has a residual below ``gps_sigma_m``); update process time (median, p95,
total) and ``realtime_factor`` = total update process time / drive time covered; ``speed``:
median update time against ``lock-batch`` (GTSAM's BFLS) and ``lock-incremental`` (IFLS) of the
same run, both medians over the updates both completed (a reference that failed is compared on
the updates before its failure). :func:`write_gnss_report` rebuilds all of it from ``runs/`` (``fejgraph report DIR``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fejgraph.errors import DataFormatError
from fejgraph.io.results import read_json, read_npz, write_json, write_npz, write_text
from realdata.gnss_holdout import Outage, nis_summary, outage_end_errors
from realdata.gnss_kitti import GnssRun

__all__ = ["EXPERIMENT", "save_run", "load_run", "summarize_run", "build_summary", "format_gnss_table",
           "format_gnss_markdown", "write_gnss_figures", "write_gnss_report"]

EXPERIMENT = "gnss-kitti"
_SHAPES = {"epoch": ("n",), "t": ("n",), "p": ("n", 3), "R": ("n", 3, 3), "P_pos": ("n", 3, 3), "z": ("n", 3),
           "withheld": ("n",), "used": ("n",), "update_cpu_ms": ("n",), "update_wall_ms": ("n",), "nis": ("n",)}
_REFERENCES = {"bfls": "lock-batch", "ifls": "lock-incremental"}


def save_run(out_dir: str | Path, run: GnssRun) -> Path:
    path = Path(out_dir) / "runs" / f"{run.variant}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_npz(path, status=np.str_(run.status), gps_sigma_m=np.float64(run.gps_sigma_m),
              covariance_errors=np.int64(run.covariance_errors), **run.arrays())
    return path


def load_run(path: str | Path) -> GnssRun:
    """A :class:`GnssRun` from ``runs/<variant>.npz`` (checked shapes; :class:`DataFormatError` otherwise)."""
    path = Path(path)
    a = read_npz(path, {k: v for k, v in _SHAPES.items()}, min_len=0)
    if "status" not in a or a["status"].dtype.kind != "U":
        raise DataFormatError(path, None, "status", "missing or not text")
    return GnssRun(path.stem, str(a["status"]), **{k: a[k] for k in _SHAPES},
                   gps_sigma_m=float(a.get("gps_sigma_m", np.nan)), covariance_errors=int(a.get("covariance_errors", 0)))


def _stats_ms(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"median": None, "p95": None, "total_s": 0.0}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "total_s": float(x.sum() / 1e3)}


def summarize_run(run: GnssRun, outages: Sequence[Outage]) -> dict:
    """One variant's ``summary.json`` entry (module docstring)."""
    u = run.used
    res = run.z[u] - run.p[u]
    span = float(run.t[-1] - run.t[0]) if run.t.size > 1 else 0.0
    cpu = _stats_ms(run.update_cpu_ms)
    return {
        "status": run.status,
        "completed": run.completed,
        "updates": int(run.t.size),
        "drive_s": span,
        "outages": outage_end_errors(run.t, run.err_m, run.withheld, outages),
        "nis_withheld": nis_summary(run.nis[run.withheld]),
        "used_fix_residual": {"n": int(u.sum()),
                              "rms_m": np.sqrt(np.mean(res ** 2, axis=0)).tolist() if u.any() else None,
                              "rms_3d_m": float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))) if u.any() else None,
                              "gps_sigma_m": run.gps_sigma_m},
        "update_cpu_ms": cpu,
        "update_wall_ms": _stats_ms(run.update_wall_ms),
        "realtime_factor": cpu["total_s"] / span if span > 0 else None,
        "covariance_errors": run.covariance_errors,
    }


def build_summary(runs: Mapping[str, GnssRun], outages: Sequence[Outage], config: dict) -> dict:
    """``summary.json``: ``config`` (with the experiment name and the outages) and one entry per variant."""
    variants = {name: summarize_run(r, outages) for name, r in runs.items()}
    for name, e in variants.items():
        e["speed"] = {}
        for short, ref in _REFERENCES.items():
            n = min(runs[name].t.size, runs[ref].t.size) if ref in runs else 0
            a = np.median(runs[name].update_cpu_ms[:n]) if n else None
            b = np.median(runs[ref].update_cpu_ms[:n]) if n else None
            e["speed"][f"median_over_{short}"] = float(a / b) if n and b > 0 else None
            e["speed"][f"updates_compared_{short}"] = int(n)
    cfg = dict(config)
    cfg["experiment"] = EXPERIMENT
    cfg["outages"] = [[o.start_s, o.end_s] for o in outages]
    return {"config": cfg, "variants": variants}


def _fmt(x, f: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, f)


def _rows(summary: dict) -> tuple[list[str], list[list[str]]]:
    n_out = len(summary["config"].get("outages", []))
    heads = (["variant", "status"] + [f"end err {k + 1} [m]" for k in range(n_out)]
             + ["mean NIS", "NIS 95% band", "N", "used-fix RMS [m]", "median ms", "p95 ms", "x BFLS", "x IFLS",
                "RT factor"])
    rows = []
    for name, e in summary["variants"].items():
        nis = e["nis_withheld"]
        band = nis["band_95"]
        rows.append([name, "completed" if e["completed"] else "FAILED"]
                    + [_fmt(o["end_error_m"], ".2f") for o in e["outages"]]
                    + [_fmt(nis["mean"], ".2f"), f"{band[0]:.2f}-{band[1]:.2f}" if band else "-", str(nis["n"]),
                       _fmt(e["used_fix_residual"]["rms_3d_m"], ".3f"), _fmt(e["update_cpu_ms"]["median"], ".2f"),
                       _fmt(e["update_cpu_ms"]["p95"], ".2f"), _fmt(e["speed"]["median_over_bfls"], ".2f"),
                       _fmt(e["speed"]["median_over_ifls"], ".2f"), _fmt(e["realtime_factor"], ".4f")])
    return heads, rows


def format_gnss_table(summary: dict) -> str:
    """Fixed-width text table of :func:`build_summary`'s result, then each failure's message."""
    heads, rows = _rows(summary)
    w = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(heads)]
    line = lambda c: "  ".join(x.ljust(w[i]) if i < 2 else x.rjust(w[i]) for i, x in enumerate(c))  # noqa: E731
    out = [line(heads)] + [line(r) for r in rows]
    out += [f"{name}: {e['status']}" for name, e in summary["variants"].items() if not e["completed"]]
    return "\n".join(out) + "\n"


def format_gnss_markdown(summary: dict) -> str:
    """``summary.md``: settings, the table, the failures, the outages."""
    cfg = summary["config"]
    heads, rows = _rows(summary)
    md = [f"# GNSS/INS on KITTI ({cfg.get('experiment')})", "",
          f"lag {cfg.get('lag_s')} s, GPS sigma {cfg.get('gps_sigma_m', float('nan')):.3f} m, every "
          f"{cfg.get('gps_every')} fix(es), bias walk `{cfg.get('bias_walk')}`, solver {cfg.get('solver', 'cholesky')}, "
          f"{len(cfg.get('outages', []))} outages of {cfg.get('outage_s')} s: "
          + ", ".join(f"[{a:.1f}, {b:.1f}) s" for a, b in cfg.get("outages", [])), "",
          "| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    md += ["", "End error: distance of the latest position estimate to the withheld fix at the last epoch of "
           "each outage ('-': the run stopped inside it). NIS: withheld fixes against the latest pose's "
           "marginal covariance (world frame) plus "
           "the GPS noise; band: chi-square 95 % for the mean of N independent 3-dof values (fixes of one "
           "outage are correlated: a narrow band). Times: process time of `update` [ms]; x BFLS / x IFLS: "
           "median over GTSAM's batch / incremental fixed-lag smoother in the same run (over the updates both "
           "completed); RT factor: total "
           "update time / drive time.", ""]
    fails = [f"- `{name}`: {e['status']}" for name, e in summary["variants"].items() if not e["completed"]]
    if fails:
        md += ["Failures:", ""] + fails + [""]
    return "\n".join(md)


# ---------------------------------------------------------------------------- figures
def _shade(ax, outages) -> None:
    for k, (a, b) in enumerate(outages):
        ax.axvspan(a, b, color="tab:red", alpha=0.08, lw=0, label="GPS outage" if k == 0 else None)


def write_gnss_figures(out_dir: str | Path, runs: Mapping[str, GnssRun], outages: Sequence[Sequence[float]]) -> list[str]:
    """``trajectory.png``, ``errors.png``, ``nis.png`` in ``out_dir``; returns the names written."""
    import matplotlib
    from matplotlib.figure import Figure

    from fejgraph.io.results import save_figure
    from fejgraph.metrics import chi2_band
    from fejgraph.viz.plots import variant_style

    out_dir = Path(out_dir)
    runs = {k: r for k, r in runs.items() if r.t.size}
    if not runs:
        return []
    ref = max(runs.values(), key=lambda r: r.t.size)
    style = {name: variant_style(name, i) for i, name in enumerate(runs)}
    first = ("batch", "lock-batch", "lock-incremental")          # references under the estimators' lines
    runs = dict(sorted(runs.items(), key=lambda kv: (kv[0] not in first, first.index(kv[0]) if kv[0] in first else 0)))
    rc = {"font.size": 10, "legend.fontsize": 8, "axes.grid": True, "grid.alpha": 0.3}
    with matplotlib.rc_context(rc):
        fig = Figure(figsize=(7.0, 6.0), layout="constrained")
        ax = fig.subplots()
        ax.plot(ref.z[:, 0], ref.z[:, 1], ".", color="0.6", ms=3, label="GPS fixes")
        ax.plot(ref.z[ref.withheld, 0], ref.z[ref.withheld, 1], "x", color="tab:red", ms=4, label="withheld fixes")
        for name, r in runs.items():
            ax.plot(r.p[:, 0], r.p[:, 1], lw=1.0, label=name, color=style[name]["color"], ls=style[name]["linestyle"])
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(loc="best", framealpha=0.85)
        ax.set_title("KITTI GNSS/INS: latest-pose estimates (top view)")
        save_figure(fig, out_dir / "trajectory.png", dpi=150)

        fig = Figure(figsize=(8.0, 4.2), layout="constrained")
        ax = fig.subplots()
        _shade(ax, outages)
        for name, r in runs.items():
            ax.semilogy(r.t, np.maximum(r.err_m, 1e-3), lw=1.0, label=name, color=style[name]["color"],
                        ls=style[name]["linestyle"])
        sd = np.sqrt(np.trace(ref.P_pos, axis1=1, axis2=2) + 3 * ref.gps_sigma_m ** 2)
        ok = np.isfinite(sd)
        ax.semilogy(ref.t[ok], sd[ok], color="0.3", lw=0.8, ls=":", label=f"{ref.variant}: sqrt(tr S)")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("|GPS fix - latest position| [m]")
        ax.legend(loc="best", framealpha=0.85, ncol=2)
        save_figure(fig, out_dir / "errors.png", dpi=150)

        fig = Figure(figsize=(8.0, 4.2), layout="constrained")
        ax = fig.subplots()
        _shade(ax, outages)
        lo1, hi1 = chi2_band(3, 1, 0.95)
        ax.axhspan(lo1, hi1, color="0.85", alpha=0.5, lw=0, label="chi2(3) 95% (one fix)")
        ax.axhline(3.0, color="0.3", lw=1.0, ls=(0, (1, 1)), label="dof = 3")
        for name, r in runs.items():
            m = r.withheld & np.isfinite(r.nis)
            if m.any():
                ax.semilogy(r.t[m], r.nis[m], ".", ms=3, label=f"{name} (mean {np.mean(r.nis[m]):.2f})",
                            color=style[name]["color"])
        n = int(ref.withheld.sum())
        if n:
            lo, hi = chi2_band(3, n, 0.95)
            ax.axhspan(lo, hi, color="tab:green", alpha=0.2, lw=0, label=f"95% band of the mean ({n} fixes)")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("NIS of withheld fixes (3 dof)")
        ax.legend(loc="best", framealpha=0.85, ncol=2)
        save_figure(fig, out_dir / "nis.png", dpi=150)
    return ["trajectory.png", "errors.png", "nis.png"]


def write_gnss_report(out_dir: str | Path, figures: bool = True) -> dict:
    """Rebuild ``summary.json``, ``summary.md`` and the figures of ``out_dir`` from ``runs/*.npz``."""
    out_dir = Path(out_dir)
    old = read_json(out_dir / "summary.json")
    cfg = old.get("config", {})
    outages = [Outage(float(a), float(b)) for a, b in cfg.get("outages", [])]
    order = list(old.get("variants", {}))
    paths = {p.stem: p for p in sorted((out_dir / "runs").glob("*.npz"))}
    if not paths:
        raise DataFormatError(out_dir / "runs", None, None, "no runs/<variant>.npz to report")
    names = [n for n in order if n in paths] + [n for n in paths if n not in order]
    runs = {n: load_run(paths[n]) for n in names}
    summary = build_summary(runs, outages, cfg)
    write_json(out_dir / "summary.json", summary)
    write_text(out_dir / "summary.md", format_gnss_markdown(summary))
    if figures:
        write_gnss_figures(out_dir, runs, cfg.get("outages", []))
    return summary
