"""A VO sweep's consistency figure with each variant over all its runs: completed runs as they are and,
for a variant that failed in some runs, those runs drawn up to their failure as a separate curve
(``run_<k>.partial.npz``). The sweep's own ``consistency.png`` titles and bands the figure by the
smallest count of completed runs, and draws a partly failed variant over its completed runs only.

    python bench/vo_consistency_until_failure.py results/vo-mono-60s-marquardt docs/figures/vo_mono_60s_marquardt_consistency.png --drop-completed standard
"""
import argparse
import json
from pathlib import Path

from fejgraph.io.results import load_partials, load_runs
from fejgraph.metrics import summarize_runs
from fejgraph.viz import figure_consistency

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("folder", type=Path)
ap.add_argument("out", type=Path)
ap.add_argument("--drop-completed", default="", help="variants whose completed runs are left out (comma-separated)")
a = ap.parse_args()
cfg = json.loads((a.folder / "sweep.json").read_text())["config"]
drop = set(filter(None, a.drop_completed.split(",")))
curves = {v: summarize_runs(rs) for v, rs in load_runs(a.folder).items() if rs and v not in drop}
for v, parts in load_partials(a.folder).items():
    parts = [p for p in parts if len(p)]
    if parts:
        curves[f"{v} (until failure, {len(parts)} runs)"] = summarize_runs(parts)
title = f"{cfg['camera']} VO room: {cfg['montecarlo']['n_runs']} runs of {cfg['duration_s']:g} s, window {cfg['window']}"
figure_consistency(a.out, curves, title)
print("wrote", a.out, {k: v["n_runs"] for k, v in curves.items()})
