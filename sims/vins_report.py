"""The VINS marginalization study's report (:mod:`sims.vins_experiment`): ``summary.json``, Table 1
(``table1.md``, ``.csv``, ``.tex``) and Fig. 7 (``fig7_px<noise>.png``) from a results folder's saved runs."""
from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Sequence

import numpy as np

from fejgraph.errors import DataFormatError
from fejgraph.io.results import write_json, write_text
from fejgraph.metrics import RunRecord, summarize_runs
from fejgraph.policies import Policy
from fejgraph.trajectory_metrics import Alignment, aligned_pose_errors
from sims.montecarlo import load_failures, load_runs, saved_config, warn_unreadable
from sims.vins_experiment import EXPERIMENT, VariantSpec, VinsStudyConfig, _config_from_dict, study_config, variant_specs

__all__ = ["write_vins_report", "format_table1", "format_table", "figure7"]


def _posyaw_ate(recs: list[RunRecord], n_steps: int) -> tuple[float, float]:
    """RMSE over all runs and the first ``n_steps`` steps of the errors after each run's own
    position+yaw alignment: ``sqrt(mean_jk e_jk^2)``."""
    errs = [aligned_pose_errors(r.T_est[:n_steps], r.T_true[:n_steps], Alignment.POS_YAW) for r in recs]
    rot, pos = (np.concatenate([e[i] for e in errs]) for i in (0, 1))
    return float(np.sqrt(np.mean(rot**2))), float(np.sqrt(np.mean(pos**2)))


def _row(spec: VariantSpec, recs: list[RunRecord], fails: list[dict]) -> dict:
    row = {"variant": spec.name, "policy": spec.policy, "fej": spec.fej, "clones": spec.clones,
           "noise_px": spec.noise_px, "ate_rot_deg": None, "ate_pos_m": None, "anees_rot": None, "anees_pos": None,
           "ate_rot_deg_posyaw": None, "ate_pos_m_posyaw": None,
           "step_ms_mean": None, "step_ms_std": None, "step_ms_median": None, "runs_ok": len(recs),
           "runs_failed": len(fails), "n_steps": 0,
           "failures": [{"run_index": f.get("run_index"), "error": f.get("error")} for f in fails]}
    if recs:
        s = summarize_runs(recs)
        ms = np.concatenate([r.step_ms[:s["n_steps"]] for r in recs])
        rot_a, pos_a = _posyaw_ate(recs, s["n_steps"])
        row.update(ate_rot_deg=s["rmse_rot_deg"], ate_pos_m=s["rmse_pos_m"], anees_rot=s["anees_rot"],
                   ate_rot_deg_posyaw=rot_a, ate_pos_m_posyaw=pos_a,
                   anees_pos=s["anees_pos"], step_ms_mean=float(ms.mean()), step_ms_std=float(ms.std()),
                   step_ms_median=float(np.median(ms)), n_steps=s["n_steps"])
    return row


def write_vins_report(out_dir: str | Path, cfg: VinsStudyConfig | None = None, config: dict | None = None) -> dict:
    """Rows from the runs on disk; writes ``summary.json``, ``table1.{md,csv,tex}`` and ``fig7_px*.png``.

    Without ``cfg`` the study is read back from ``DIR/sweep.json`` (what ``fejgraph report DIR`` does).
    """
    out_dir = Path(out_dir)
    bad: list = []
    if cfg is None:
        config = saved_config(out_dir, bad)
        if config.get("experiment") != EXPERIMENT:
            warn_unreadable(out_dir, bad)
            raise DataFormatError(out_dir, None, None, "no readable sweep.json or summary.json of a VINS study")
        cfg = _config_from_dict(config)
    specs = variant_specs(cfg)
    names = [s.name for s in specs]
    recs, fails = load_runs(out_dir, names, unreadable=bad), load_failures(out_dir, names, unreadable=bad)
    rows = [_row(s, recs.get(s.name, []), fails.get(s.name, [])) for s in specs]
    summary = {"config": config if config is not None else study_config(cfg), "rows": rows,
               "unreadable": warn_unreadable(out_dir, bad)}
    write_json(out_dir / "summary.json", summary)
    md, csv_text, tex = format_table1(rows)
    for u in summary["unreadable"]:
        md += f"\n{u['file']} could not be read and is left out: {u['reason']}\n"
    write_text(out_dir / "table1.md", md)
    write_text(out_dir / "table1.csv", csv_text)
    write_text(out_dir / "table1.tex", tex)
    for px in cfg.noise_px:
        figure7(out_dir / f"fig7_px{px:g}.png", [r for r in rows if r["noise_px"] == px], cfg)
    return summary


def _f(x, fmt: str) -> str:
    return "-" if x is None or not np.isfinite(x) else format(x, fmt)


_LABEL = {"lock-batch": "LOCK (batch FLS)", "lock-incremental": "LOCK (iSAM2 FLS)", "batch": "BATCH (iSAM2)"}


def _table_rows(rows: Sequence[dict]) -> list[list[str]]:
    out = []
    for r in rows:
        algo = _LABEL.get(r["policy"], r["policy"].upper())
        fej = "" if r["policy"] in _LABEL else ("FEJ" if r["fej"] else "No-FEJ")
        total = r["runs_ok"] + r["runs_failed"]
        out.append([f"{r['noise_px']:g} px", str(r["clones"]) if r["clones"] else "-", fej, algo,
                    f"{_f(r['ate_rot_deg'], '.3f')} / {_f(r['ate_pos_m'], '.3f')}",
                    f"{_f(r.get('ate_rot_deg_posyaw'), '.3f')} / {_f(r.get('ate_pos_m_posyaw'), '.3f')}",
                    f"{_f(r['anees_rot'], '.3g')} / {_f(r['anees_pos'], '.3g')}",
                    f"{_f(r['step_ms_mean'], '.1f')} ± {_f(r['step_ms_std'], '.1f')}",
                    f"{r['runs_ok']}/{total}"])
    return out


_HEAD = ["σ", "N", "FEJ", "Algo.", "ATE (deg / m)", "ATE pos+yaw aligned (deg / m)", "NEES (3/3)", "Time (ms)",
         "runs ok"]


def format_table1(rows: Sequence[dict]) -> tuple[str, str, str]:
    """Table 1's layout as (markdown, CSV, LaTeX); times are mean ± std over all steps of all runs."""
    body = _table_rows(rows)
    md = "| " + " | ".join(_HEAD) + " |\n|" + "---|" * len(_HEAD) + "\n"
    md += "".join("| " + " | ".join(r) + " |\n" for r in body)
    buf = io.StringIO()
    w = csv.writer(buf)
    cols = ("ate_rot_deg", "ate_pos_m", "ate_rot_deg_posyaw", "ate_pos_m_posyaw", "anees_rot", "anees_pos",
            "step_ms_mean", "step_ms_std", "runs_ok", "runs_failed")
    w.writerow(["noise_px", "clones", "fej", "policy", *cols])
    for r in rows:
        w.writerow([r["noise_px"], r["clones"], r["fej"], r["policy"]] + [r.get(k) for k in cols])
    esc = lambda s: s.replace("±", r"$\pm$").replace("σ", r"$\sigma$").replace("_", r"\_")  # noqa: E731
    tex = ("\\begin{tabular}{" + "l" * len(_HEAD) + "}\n\\hline\n" + " & ".join(esc(h) for h in _HEAD) + " \\\\\n\\hline\n"
           + "".join(" & ".join(esc(c) for c in r) + " \\\\\n" for r in body) + "\\hline\n\\end{tabular}\n")
    return md, buf.getvalue(), tex


def format_table(summary: dict) -> str:
    """The markdown Table 1 of a ``summary.json`` (for ``fejgraph report``)."""
    return format_table1(summary["rows"])[0]


def figure7(path: Path, rows: Sequence[dict], cfg: VinsStudyConfig):
    """Fig. 7: per policy, one bar per (N, FEJ/No-FEJ); ATE and ANEES panels."""
    from fejgraph.viz.plots import figure_grouped_bars

    groups = [Policy.parse(p).value for p in cfg.policies]
    panels = {"ATE orientation [deg]": "ate_rot_deg", "ATE position [m]": "ate_pos_m",
              "ANEES orientation (3)": "anees_rot", "ANEES position (3)": "anees_pos"}
    by = {(r["policy"], r["fej"], r["clones"]): r for r in rows}
    data = {}
    for title, key in panels.items():
        series = {}
        for n in cfg.clones:
            for fej in cfg.fej:
                vals = [by.get((g, fej, n), {}).get(key) for g in groups]
                series[f"N={n} {'F' if fej else 'N'}"] = [np.nan if v is None else v for v in vals]
        data[title] = series
    px = rows[0]["noise_px"] if rows else 0
    return figure_grouped_bars(path, [g.upper() for g in groups], data,
                               log={"ANEES orientation (3)": True, "ANEES position (3)": True},
                               ref_lines={"ANEES orientation (3)": 3.0, "ANEES position (3)": 3.0},
                               title=f"{px:g} px: F = FEJ, N = No-FEJ")
