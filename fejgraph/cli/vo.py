"""'fejgraph vo': the VO room Monte-Carlo consistency study (Dong-Si & Mourikis 2012, Fig. 2/3).

Wraps sims.vo_experiment.run_vo_study (a VoStudyConfig). Prints the per-variant table (ANEES, RMSE, step
time, runs ok/failed) and writes DIR/summary.json, summary.md, summary.csv, consistency.png,
nees_components.png, trajectories.png and DIR/runs/<variant>/run_<k>.npz. The defaults are a
short stereo comparison (4 runs of 30 s, FEJ / STANDARD / BATCH; 3.2 minutes measured on two shared cores);
the paper's study is '--runs 50 --duration 60' (or longer) for mono and stereo.

'--resume [DIR]' continues the sweep in DIR (or --out): finished runs are skipped, and every
setting not given on the command line is taken from DIR/sweep.json; a setting given that differs
from it is refused (--runs and --variants may change), as is a folder of another study.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from fejgraph.cli._args import (add_live_viewer, add_overwrite_progress, check_save, non_negative_int, positive_float,
                                positive_int, refuse_changed_settings)

#: Defaults of every setting ('None' on the parser, so that --resume can tell "not given").
DEFAULTS = {"camera": "stereo", "runs": 4, "seed": 0, "duration_s": 30.0,
            "variants": "fej,standard,batch", "window": 40, "batch_backend": "lm",
            "fixed_definition": "blanket", "landmark_exit": "last-observer"}
DEFAULT_OUT = Path("results/vo")
VARIANT_NAMES = "batch, fej, standard, fixed, lock-batch, lock-incremental"
#: Options that set a field of sims.vo_room.VoRoomConfig (None: the config's default).
ROOM_OPTIONS = ("camera_direction", "wall_offset_m")
ROOM_FLAGS = {"camera_direction": "--camera-direction", "wall_offset_m": "--wall-offset"}
#: Settings a resumed sweep keeps (--runs and --variants may change: each run depends on its seeds alone).
RESUME_FIXED = {"camera": "--camera", "seed": "--seed", "duration_s": "--duration", "window": "--window",
                "batch_backend": "--batch-backend", "fixed_definition": "--fixed-definition",
                "landmark_exit": "--landmark-exit"}


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("vo", help="VO room Monte-Carlo consistency study (mono / stereo)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = DEFAULTS
    p.add_argument("--camera", choices=("mono", "stereo"), help=f"camera (default: {d['camera']})")
    p.add_argument("--runs", type=positive_int, metavar="N", help=f"Monte-Carlo runs (default: {d['runs']})")
    p.add_argument("--seed", type=non_negative_int, metavar="S", help=f"base seed of map and noise (default: {d['seed']})")
    p.add_argument("--duration", dest="duration_s", type=positive_float, metavar="SECONDS",
                   help=f"simulated time per run, the same for every variant (default: {d['duration_s']:g})")
    p.add_argument("--variants", metavar="V1,V2,...",
                   help=f"comma-separated estimators out of {VARIANT_NAMES} (default: {d['variants']})")
    p.add_argument("--window", type=positive_int, metavar="POSES",
                   help=f"sliding-window size in poses (default: {d['window']}, the paper's)")
    p.add_argument("--camera-direction", dest="camera_direction", choices=("outward", "forward", "inward"),
                   help="where the camera looks from the circle (default: outward; the paper does not say)")
    p.add_argument("--wall-offset", dest="wall_offset_m", type=positive_float, metavar="M",
                   help="features lie within M of the walls (default: 0.5 stereo, 3 mono)")
    p.add_argument("--batch-backend", dest="batch_backend", choices=("lm", "isam2", "smoother"),
                   help="BATCH as GTSAM's LM over the whole history (lm), GTSAM iSAM2 relinearizing "
                        f"everything every step (isam2), or our LM over all states (default: {d['batch_backend']})")
    p.add_argument("--fixed-definition", dest="fixed_definition", choices=("blanket", "blanket-prior", "removed"),
                   help="what fixed means (fejgraph.backends.vo_fixed): x_R "
                        "frozen, prior dropped (blanket); x_R frozen, prior kept (blanket-prior); x_M held "
                        f"fixed with its measurements (removed) (default: {d['fixed_definition']})")
    p.add_argument("--landmark-exit", dest="landmark_exit", choices=("last-observer", "first-observer", "track-end"),
                   help="when a landmark leaves the window under fej/standard (fejgraph.backends.vo_landmark_exit) "
                        f"(default: {d['landmark_exit']})")
    p.add_argument("--out", type=Path, metavar="DIR", help=f"results folder (default: {DEFAULT_OUT})")
    p.add_argument("--workers", type=positive_int, metavar="N",
                   help=f"local worker processes (default: the core count, {os.cpu_count()})")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on a Dask cluster instead of local processes (extra 'dist')")
    p.add_argument("--resume", nargs="?", const=True, default=False, metavar="DIR",
                   help="continue the sweep in DIR (default: --out), skipping finished runs")
    add_overwrite_progress(p)
    add_live_viewer(p)
    p.set_defaults(func=run)
    return p


def resolve_settings(args: argparse.Namespace) -> tuple[dict, Path, bool]:
    """'(settings, out_dir, resume)': command line, else (when resuming) DIR/sweep.json, else DEFAULTS."""
    from fejgraph.cli.main import CliError
    from sims.vo_experiment import saved_study_settings

    resume = args.resume is not False
    out = args.out
    if isinstance(args.resume, str):
        if out is not None and Path(args.resume).resolve() != out.resolve():
            raise CliError(f"--resume {args.resume} and --out {out} name different folders")
        out = Path(args.resume)
    out = out if out is not None else DEFAULT_OUT
    if resume and args.overwrite:
        raise CliError("--resume and --overwrite exclude each other")
    saved = saved_study_settings(out) if resume else {}
    if resume:
        given = {k: getattr(args, k) for k in RESUME_FIXED} | {k: getattr(args, k) for k in ROOM_OPTIONS}
        refuse_changed_settings(given, {**saved, **(saved.get("room") or {})}, RESUME_FIXED | ROOM_FLAGS, out)
    settings = {}
    for key, default in DEFAULTS.items():
        given = getattr(args, key)
        settings[key] = given if given is not None else saved.get(key, default)
    room = dict(saved.get("room") or {})
    for key in ROOM_OPTIONS:
        if getattr(args, key, None) is not None:
            room[key] = getattr(args, key)
    settings["room"] = room
    return settings, out, resume


def run(args: argparse.Namespace) -> int:
    from sims.vo_experiment import VoStudyConfig, check_out_dir, check_run_settings, run_vo_study
    from sims.vo_report import format_table

    s, out, resume = resolve_settings(args)
    cfg = VoStudyConfig(**{k: s[k] for k in VoStudyConfig.__dataclass_fields__})
    variants = list(cfg.variants)
    check_run_settings(s["runs"], s["seed"], args.workers, args.scheduler)
    check_out_dir(out, resume, args.overwrite)
    check_save(args)
    if args.rerun or args.save:
        from fejgraph.cli.view import record_live_vo

        record_live_vo(s, variants, save=args.save)
    workers = args.workers or os.cpu_count() or 1
    where = args.scheduler or f"{min(workers, s['runs'])} local worker(s)"
    room = "".join(f", {k} {v}" for k, v in s["room"].items())
    print(f"fejgraph vo: {s['runs']} {s['camera']} run(s) of {s['duration_s']:g} s, variants "
          f"{','.join(variants)}, window {s['window']}{room}, seed {s['seed']}, on {where} -> {out}"
          f"{' (resume)' if resume else ''}", file=sys.stderr)
    t0 = time.perf_counter()
    summary = run_vo_study(cfg, s["runs"], s["seed"], out, workers=workers, scheduler=args.scheduler, resume=resume,
                           progress=args.progress, overwrite=args.overwrite)
    wall = time.perf_counter() - t0
    print(format_table(summary), end="")
    figures = [p.name for p in sorted(out.glob("*.png"))]
    print(f"\nwrote {out}/summary.json, summary.md, summary.csv, {', '.join(figures) or 'no figures'} and "
          f"runs/<variant>/run_<k>.npz ({wall:.1f} s wall)")
    return report_failures(summary, out)


def report_failures(summary: dict, out: Path) -> int:
    """One stderr line per variant with failed runs (count and first error); exit code 1 if no
    variant has a successful run, else 0."""
    for name, d in summary.get("details", {}).items():
        fails = d.get("failures") or []
        if fails:
            f = fails[0]
            print(f"fejgraph vo: {name}: {len(fails)} run(s) failed, first run {f.get('run_index')}: "
                  f"{' '.join(str(f.get('error')).split())} (all in {out}/summary.md)", file=sys.stderr)
    if not any(e.get("runs_ok") for e in summary.get("variants", {}).values()):
        print(f"fejgraph vo: error: no run of any variant succeeded (see {out}/summary.md)", file=sys.stderr)
        return 1
    return 0
