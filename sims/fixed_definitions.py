"""The FIXED (FE-VO) definitions of :mod:`fejgraph.backends.vo_fixed` side by side, mono and stereo, on the same seeds.

    python -m sims.fixed_definitions --runs 4 --duration 60 --mono-duration 30 --seed 0 --out results/fixed-definitions

Runs, per camera, ``fejgraph vo`` sweeps into ``OUT/<camera>-<name>``: FEJ and FIXED ``"blanket"``,
FIXED ``"blanket-prior"`` and ``"removed"``; a finished sweep is resumed (skipped), so a second call only
rewrites the table. Writes ``docs/figures/vo_fixed_definitions.md``
(``--table``): ANEES (6, rot, pos) and RMSE per definition over runs ``0 .. runs-1`` of every
sweep (the same seeds), with the paper's FE-VO values.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from fejgraph.backends.vo_fixed import FIXED_DEFINITIONS
from fejgraph.io.results import write_json, write_text

from sims.vo_experiment import VoStudyConfig, run_vo_study

PAPER = {"mono": {"fej": 6.09, "fixed": 68.68}, "stereo": {"fej": 6.50, "fixed": 52.48}}
#: (sweep name, variants, FIXED definition)
SWEEPS = (("blanket", "fej,fixed", "blanket"),
          ("removed", "fixed", "removed"),
          ("blanket-prior", "fixed", "blanket-prior"))


def run_all(runs: int, durations: dict, seed: int, out: Path, workers: int | None) -> dict:
    """Run (or resume) every sweep (``durations``: camera -> seconds); returns
    ``{camera: {row name: summary of runs 0 .. runs-1}}``."""
    from fejgraph.io.results import load_runs
    from fejgraph.metrics import summarize_runs

    rows: dict = {}
    for camera, duration_s in durations.items():
        rows[camera] = {}
        for name, variants, definition in SWEEPS:
            d = out / f"{camera}-{name}"
            resume = (d / "sweep.json").exists()
            cfg = VoStudyConfig(camera, duration_s, variants, fixed_definition=definition)
            run_vo_study(cfg, runs, seed, d, workers=workers, resume=resume, progress=False)
            recs = load_runs(d, runs=range(runs))
            for v in variants.split(","):
                label = "FEJ" if v == "fej" else f"FIXED {definition}"
                ok = recs.get(v, [])
                s = summarize_runs(ok) if ok else {}
                rows[camera][label] = {k: s.get(k) for k in ("anees", "anees_rot", "anees_pos", "rmse_rot_deg",
                                                             "rmse_pos_m")}
                rows[camera][label].update(runs_ok=len(ok), runs_failed=runs - len(ok), duration_s=duration_s)
    return rows


def _f(x) -> str:
    return "-" if x is None else (f"{x:.0f}" if abs(x) >= 1e4 else f"{x:.3g}")


def table(rows: dict, runs: int, durations: dict, seed: int) -> str:
    out = [f"# FIXED (FE-VO) definitions, VO room, runs 0-{runs - 1}, base seed {seed}", "",
           "`python -m sims.fixed_definitions --runs %d --duration %g --mono-duration %g --seed %d`"
           % (runs, durations["stereo"], durations["mono"], seed), "",
           "Definitions (`fejgraph/backends/vo_fixed.py`):", ""]
    out += [f"- `{k}`: {v}" for k, v in FIXED_DEFINITIONS.items()]
    for camera, entries in rows.items():
        out += ["", f"## {camera}, {durations.get(camera, 0):g} s", "",
                "| estimator | ANEES (6) | ANEES rot / pos | RMSE rot [deg] | RMSE pos [m] | runs ok / failed | paper ANEES |",
                "|---|---|---|---|---|---|---|"]
        for label, e in entries.items():
            paper = PAPER[camera]["fej" if label == "FEJ" else "fixed"]
            out.append(f"| {label} | {_f(e.get('anees'))} | {_f(e.get('anees_rot'))} / {_f(e.get('anees_pos'))} | "
                       f"{_f(e.get('rmse_rot_deg'))} | {_f(e.get('rmse_pos_m'))} | "
                       f"{e.get('runs_ok')} / {e.get('runs_failed')} | {paper} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--mono-duration", type=float, default=None, help="mono run length (default: --duration)")
    p.add_argument("--cameras", default="stereo,mono")
    p.add_argument("--out", type=Path, default=Path("results/fixed-definitions"))
    p.add_argument("--table", type=Path, default=Path("docs/figures/vo_fixed_definitions.md"))
    a = p.parse_args(argv)
    durations = {c: (a.mono_duration or a.duration) if c == "mono" else a.duration for c in a.cameras.split(",")}
    rows = run_all(a.runs, durations, a.seed, a.out, a.workers)
    text = table(rows, a.runs, {"stereo": a.duration, "mono": a.mono_duration or a.duration, **durations}, a.seed)
    write_text(a.table, text)
    write_json(a.out / "rows.json", rows)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
