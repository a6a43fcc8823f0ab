"""The observability monitor against the NEES it predicts, per run of a saved VO or VINS study.

    python bench/monitor_nees.py results/vo-stereo-60s [--variants fej,standard]

For every saved run (``DIR/runs/<variant>/run_<k>.npz``) prints the monitor's record
(:mod:`fejgraph.observability`: information the marginal priors gained along the unobservable
directions, per marginalization; median, mean and max over the run) beside the run's ANEES (6-dof, latest
pose), and the Spearman rank correlation between the run's mean monitor value and its ANEES over
the runs of each variant and over all runs together.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from fejgraph.io.results import load_runs
from fejgraph.metrics import SPURIOUS_EXTRAS, nees, pose_errors


def run_rows(out_dir: Path, variants=None) -> list[dict]:
    rows = []
    for v, recs in load_runs(out_dir, variants).items():
        for r in recs:
            x = next((np.asarray(r.extras[n], float) for n in SPURIOUS_EXTRAS if n in r.extras), None)
            if x is None:
                continue
            x = x[np.isfinite(x)]
            e = nees(pose_errors(r.T_est[None], r.T_true[None]), r.P[None])[0]
            rows.append({"variant": v, "run": r.run_index, "anees": float(np.mean(e)),
                         "median": float(np.median(x)) if len(x) else np.nan,
                         "mean": float(np.mean(x)) if len(x) else np.nan,
                         "max": float(x.max()) if len(x) else np.nan, "records": int(len(x))})
    return rows


def _spearman(rows) -> str:
    a = np.array([[r["mean"], r["anees"]] for r in rows if np.isfinite(r["mean"])])
    if len(a) < 3 or np.ptp(a[:, 0]) == 0:
        return "n/a (fewer than 3 runs or a constant monitor)"
    rho, p = spearmanr(a[:, 0], a[:, 1])
    return f"{rho:+.2f} (p = {p:.2g}, {len(a)} runs)"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--variants", default=None, help="comma-separated subset")
    args = ap.parse_args(argv)
    rows = run_rows(args.out_dir, args.variants.split(",") if args.variants else None)
    print(f"{'variant':24s}{'run':>4s}{'ANEES':>10s}{'monitor median':>16s}{'mean':>10s}{'max':>10s}{'records':>9s}")
    for r in rows:
        print(f"{r['variant']:24s}{r['run']:>4}{r['anees']:10.3f}{r['median']:16.3g}{r['mean']:10.3g}{r['max']:10.3g}{r['records']:9d}")
    for v in sorted({r["variant"] for r in rows}):
        print(f"Spearman(monitor mean, ANEES) over {v}: {_spearman([r for r in rows if r['variant'] == v])}")
    print(f"Spearman(monitor mean, ANEES) over all runs: {_spearman(rows)}")


if __name__ == "__main__":
    main()
