"""Run-to-run spread of a VO/VINS sweep folder, optionally against another sweep's published summary.

For every variant: the mean of the per-run ANEES (6-dof, orientation, position; each run's NEES
averaged over its steps, so the mean equals the summary's ANEES), their run-to-run standard
deviation ``sd`` and the standard error of the mean ``se = sd / sqrt(M)``. With ``--reference
SUMMARY.md`` (a sweep's ``summary.md``, e.g. ``docs/figures/vo_stereo_60s_summary.md``, whose
per-run files are not kept) it adds the reference's value and ``(mean - reference) / se``: how
many of this sweep's standard errors separate the two means. ``--same-steps-as VARIANT`` pools
every variant's NEES over the steps that VARIANT's failed runs completed (``run_<k>.partial.npz``),
as the summary's until-failure ANEES does for VARIANT itself.

    python bench/sweep_spread.py results/vo-stereo-60s-engine --reference docs/figures/vo_stereo_60s_summary.md
    python bench/sweep_spread.py results/vo-mono-60s-engine --same-steps-as standard
"""
from __future__ import annotations

import argparse
import re

import numpy as np

from fejgraph.io.results import load_partials, load_runs
from fejgraph.metrics import nees, nees_pos_world, nees_rot, pose_errors

COLUMNS = ("anees", "anees_rot", "anees_pos")


def run_anees(rec) -> np.ndarray:
    """(6-dof, orientation, position) NEES of one run, each averaged over its steps."""
    xi = pose_errors(rec.T_est, rec.T_true)
    return np.array([np.mean(nees(xi, rec.P)), np.mean(nees_rot(xi, rec.P)),
                     np.mean(nees_pos_world(rec.T_est, rec.T_true, rec.P))])


def read_reference(path: str) -> dict[str, np.ndarray]:
    """``{variant: (anees, anees_rot, anees_pos)}`` from a summary.md table (``n/a`` rows left out)."""
    out = {}
    for line in open(path, encoding="utf-8"):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 4 and re.fullmatch(r"[a-z][a-z-]*", cells[0]):
            try:
                out[cells[0]] = np.array([float(c) for c in cells[1:4]])
            except ValueError:
                continue
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--reference", help="a summary.md to compare the means with")
    ap.add_argument("--same-steps-as", metavar="VARIANT", help="pool NEES over the steps VARIANT's failed runs completed")
    a = ap.parse_args(argv)
    runs = load_runs(a.folder)
    ref = read_reference(a.reference) if a.reference else {}
    print("variant   runs  " + "  ".join(f"{c:>9s} {'sd':>7s} {'se':>7s}" + (f" {'ref':>8s} {'d/se':>6s}" if ref else "")
                                         for c in COLUMNS))
    for var, recs in runs.items():
        if not recs:
            continue
        x = np.array([run_anees(r) for r in recs])
        m, sd = x.mean(0), (x.std(0, ddof=1) if len(x) > 1 else np.zeros(3))
        se = sd / np.sqrt(len(x))
        cells = []
        for i in range(3):
            c = f"{m[i]:9.3f} {sd[i]:7.3f} {se[i]:7.3f}"
            if ref:
                r = ref.get(var)
                c += f" {r[i]:8.3f} {(m[i] - r[i]) / se[i]:+6.1f}" if r is not None and se[i] > 0 else f" {'-':>8s} {'-':>6s}"
            cells.append(c)
        print(f"{var:9s} {len(x):4d}  " + "  ".join(cells))
        worst = np.argsort(x[:, 0])[::-1][:3]
        print(f"          largest per-run ANEES: " + ", ".join(f"run {recs[k].run_index} {x[k, 0]:.2f}" for k in worst))
    if a.same_steps_as:
        parts = {r.run_index: len(r) for r in load_partials(a.folder, [a.same_steps_as]).get(a.same_steps_as, [])}
        print(f"\nover the steps {a.same_steps_as}'s {len(parts)} failed run(s) completed ({sum(parts.values())} steps):")
        for var, recs in list(runs.items()) + [(a.same_steps_as, load_partials(a.folder, [a.same_steps_as])[a.same_steps_as])]:
            sel = [(r, parts[r.run_index]) for r in recs if r.run_index in parts]
            if not sel:
                continue
            e = np.concatenate([nees(pose_errors(r.T_est[:n], r.T_true[:n]), r.P[:n]) for r, n in sel])
            er = np.concatenate([nees_rot(pose_errors(r.T_est[:n], r.T_true[:n]), r.P[:n]) for r, n in sel])
            ep = np.concatenate([nees_pos_world(r.T_est[:n], r.T_true[:n], r.P[:n]) for r, n in sel])
            ok = np.isfinite(e) & np.isfinite(er) & np.isfinite(ep)
            print(f"  {var:9s} {len(sel):3d} runs, {int(ok.sum())} finite steps: ANEES {e[ok].mean():.3f} "
                  f"(rot {er[ok].mean():.3f} / pos {ep[ok].mean():.3f})")


if __name__ == "__main__":
    main()
