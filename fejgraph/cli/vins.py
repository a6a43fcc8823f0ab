"""'fejgraph vins': the VINS marginalization study (Chen et al. 2023, Table 1 and Fig. 7).

Wraps sims.vins_experiment.run_vins_study. Every run simulates the trajectory once per noise
level and runs, on the same measurements, each policy (keep, drop, marg, cklam) with FEJ on
and off for each shifting-window size N (--clones), GTSAM's fixed-lag smoothers with the
matching window (LOCK) and iSAM2 over the whole history (BATCH). Writes DIR/summary.json
({"config", "rows"}), DIR/table1.md/.csv/.tex, DIR/fig7_px<noise>.png and
DIR/runs/<variant>/run_<k>.npz (failed runs as run_<k>.failed.json). A run that stops is
recorded as failed, the sweep goes on; '--resume' continues a sweep in --out.

The paper's study: --trajectory gore --runs 20 --noise-px 1,3
--clones 1,3,6 (one run of all 8 + 2 LOCK variants per N plus BATCH takes tens of minutes
per noise level on one core).

'--rerun' first re-runs run 0 (the same seeds as runs/<variant>/run_0.npz) of every variant in
this process, streaming each step live to the rerun viewer (extra 'viz'): true and estimated
trajectories, the window with its first estimates, marginalized clones, landmarks, the latest
pose's covariance ellipsoid, NEES and errors (entity paths world/estimate/<variant>/...,
metrics/<variant>/...); '--save FILE.rrd' writes that recording instead of opening a viewer.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fejgraph.cli._args import (add_live_viewer, add_overwrite_progress, check_save, non_negative_int, positive_float,
                                positive_int, refuse_changed_settings)

DEFAULT_OUT = Path("results/vins")
#: Defaults of the study settings ('None' on the parser, so that --resume can tell "not given").
DEFAULTS = {"trajectory": "builtin", "policies": ("keep", "drop", "marg", "cklam"), "fej": (True, False),
            "clones": (1, 3, 6), "noise_px": (1.0,), "references": ("lock-batch", "lock-incremental", "batch"),
            "window": 10, "lm_lambda_initial": None, "duration_s": None, "runs": 2, "seed": 0,
            "ended_tracks": "marginalize"}
#: Settings a resumed sweep keeps; the variant lists and --runs may change (each run depends on its seeds alone).
RESUME_FIXED = {"trajectory": "--trajectory", "window": "--window", "lm_lambda_initial": "--lm-lambda-initial",
                "duration_s": "--duration", "seed": "--seed",
                "ended_tracks": "--ended-tracks"}


def _csv(cast):
    def parse(s: str):
        try:
            vals = tuple(cast(x.strip()) for x in s.split(",") if x.strip())
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if not vals:
            raise argparse.ArgumentTypeError("empty list")
        return vals
    return parse


def _on_off(s: str) -> bool:
    s = s.strip().lower()
    if s in ("on", "true", "fej", "1"):
        return True
    if s in ("off", "false", "nofej", "no-fej", "0"):
        return False
    raise ValueError(f"--fej takes on/off, got {s!r}")


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("vins", help="VINS marginalization-policy study with and without FEJ (Table 1, Fig. 7)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = DEFAULTS
    p.add_argument("--trajectory", metavar="{builtin,gore,PATH}",
                   help="built-in 3-D path, 'gore' (the paper's trajectory, packaged: fejgraph.data) "
                        "or a TUM trajectory file (default: builtin)")
    p.add_argument("--policies", type=_csv(str), metavar="P1,P2",
                   help="policies out of keep, drop, marg, cklam, or 'none' (only the references; default: all four)")
    p.add_argument("--fej", type=_csv(_on_off), metavar="on,off", help="FEJ settings to run (default: on,off)")
    p.add_argument("--clones", type=_csv(int), metavar="N1,N2",
                   help="shifting-window sizes: clones marginalized together (default: 1,3,6)")
    p.add_argument("--noise-px", dest="noise_px", type=_csv(float), metavar="S1,S2",
                   help="pixel noise sigmas (default: 1)")
    p.add_argument("--references", type=_csv(str), metavar="R1,R2",
                   help="GTSAM references out of lock-batch, lock-incremental, batch, or 'none' (default: all three)")
    p.add_argument("--window", type=positive_int, metavar="CLONES",
                   help=f"clones kept after each marginalization (default: {d['window']})")
    p.add_argument("--lm-lambda-initial", dest="lm_lambda_initial", type=positive_float,
                   metavar="L", help="initial Levenberg-Marquardt damping of the sliding-window smoothers "
                   "(default: 1e-5, GTSAM's; LOCK and BATCH keep GTSAM's own)")
    p.add_argument("--ended-tracks", dest="ended_tracks", choices=("remain", "marginalize"),
                   help="DROP and CKLAM: a landmark the newest frame no longer observes stays while a clone sees it "
                        "(remain) or leaves with the marginalized clone that sees it, its measurements marginalized "
                        f"(marginalize) (default: {d['ended_tracks']})")
    p.add_argument("--runs", type=positive_int, metavar="N", help=f"Monte-Carlo runs (default: {d['runs']})")
    p.add_argument("--seed", type=non_negative_int, metavar="S", help=f"base seed of map and noise (default: {d['seed']})")
    p.add_argument("--duration", dest="duration_s", type=positive_float, metavar="SECONDS",
                   help="simulated seconds per run (default: the whole trajectory)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR", help=f"results folder (default: {DEFAULT_OUT})")
    p.add_argument("--workers", type=positive_int, default=1, metavar="N", help="local worker processes (default: 1)")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in --out, skipping finished runs; settings not given are taken from "
                        "its sweep.json, settings given must equal them (but the variant lists and --runs)")
    p.add_argument("--retry-failed", action="store_true",
                   help="with --resume, run the variant runs recorded as failed again (a success replaces the record)")
    add_overwrite_progress(p)
    add_live_viewer(p)
    p.set_defaults(func=run)
    return p


def resolve_settings(args: argparse.Namespace) -> dict:
    """The study's settings: command line, else (with --resume) --out's sweep.json, else DEFAULTS."""
    from sims.vins_experiment import saved_study_settings

    saved = saved_study_settings(args.out) if args.resume else {}
    if args.resume:
        refuse_changed_settings({k: getattr(args, k) for k in RESUME_FIXED}, saved, RESUME_FIXED, args.out)
    s = {}
    for key, default in DEFAULTS.items():
        given = getattr(args, key)
        s[key] = given if given is not None else saved.get(key, default)
    for key in ("policies", "references"):
        s[key] = tuple(x for x in s[key] if x != "none")
    return s


def run(args: argparse.Namespace) -> int:
    from fejgraph.cli.main import CliError
    from sims.montecarlo import check_sweep_folder, check_sweep_settings
    from sims.vins_experiment import EXPERIMENT, VinsStudyConfig, check_vins_study, run_vins_study
    from sims.vins_report import format_table1

    if args.retry_failed and not args.resume:
        raise CliError("--retry-failed retries the failed runs of a sweep being resumed: pass --resume as well")
    if args.resume and args.overwrite:
        raise CliError("--resume and --overwrite exclude each other")
    s = resolve_settings(args)
    refs, policies = s["references"], s["policies"]
    if not policies and not refs:
        raise CliError("nothing to run: --policies none needs at least one --references entry")
    cfg = VinsStudyConfig(trajectory=str(s["trajectory"]), policies=policies, fej=tuple(s["fej"]),
                          clones=tuple(s["clones"]), noise_px=tuple(s["noise_px"]), duration_s=s["duration_s"],
                          window=s["window"], references=refs, lm_lambda_initial=s["lm_lambda_initial"],
                          ended_tracks=s["ended_tracks"])
    check_sweep_settings(s["runs"], s["seed"], args.workers)
    check_vins_study(cfg)  # reads the trajectory once: a bad file is one error
    check_sweep_folder(args.out, EXPERIMENT, args.resume, args.overwrite)  # before anything runs
    check_save(args)
    print(f"fejgraph vins: {s['runs']} run(s) on {cfg.trajectory}"
          f"{'' if cfg.duration_s is None else f' ({cfg.duration_s:g} s)'}, policies {','.join(cfg.policies) or 'none'}, "
          f"FEJ {','.join('on' if f else 'off' for f in cfg.fej)}, N {','.join(map(str, cfg.clones))}, "
          f"noise {','.join(f'{x:g}' for x in cfg.noise_px)} px, references {','.join(refs) or 'none'} -> {args.out}",
          file=sys.stderr)
    if args.rerun or args.save:
        record_live_vins(cfg, s["seed"], save=args.save)
    t0 = time.perf_counter()
    summary = run_vins_study(cfg, s["runs"], s["seed"], args.out, workers=args.workers, resume=args.resume,
                             retry_failed=args.retry_failed, overwrite=args.overwrite, progress=args.progress)
    md, _, _ = format_table1(summary["rows"])
    print(md, end="")
    print(f"\nwrote {args.out}/summary.json, table1.md/.csv/.tex, fig7_px*.png and runs/ "
          f"({time.perf_counter() - t0:.1f} s wall)")
    for r in summary["rows"]:
        if r["failures"]:
            f = r["failures"][0]
            print(f"fejgraph vins: {r['variant']}: {r['runs_failed']} run(s) failed, first run {f['run_index']}: "
                  f"{' '.join(str(f['error']).split())}", file=sys.stderr)
    return 0 if any(r["runs_ok"] for r in summary["rows"]) else 1


def record_live_vins(cfg, seed: int, save: Path | None = None, run_index: int = 0) -> dict:
    """The hook behind 'fejgraph vins --rerun [--save FILE.rrd]': run ``run_index`` of the study
    (seeds :func:`sims.montecarlo.run_seeds`, so the same run as ``runs/<variant>/run_<k>.npz``)
    once more in this process, every variant of ``cfg`` (a ``VinsStudyConfig``) on the same
    measurements, logging each step live (:func:`fejgraph.viz.viewer.log_live`) to a spawned
    viewer, or to ``save``. Returns ``{variant: steps logged}``; a failing variant is reported on
    stderr and skipped.
    """
    import numpy as np

    from fejgraph.cli.view import _rerun_log, live_variant, report_logged
    from sims.montecarlo import run_seeds
    from sims.vins import VinsSimConfig, build_vins_sim
    from sims.vins_experiment import _trajectory, make_backend, variant_specs
    from sims.vins_run import run_vins

    rl = _rerun_log()
    map_seed, noise_seed = run_seeds(int(seed), run_index)
    traj = _trajectory(cfg.trajectory, cfg.builtin_duration_s)
    specs = variant_specs(cfg)
    log = rl.RerunLogger(rl.open_recording(save, spawn=save is None, recording_id=f"vins-run{run_index}"))
    out = {}
    try:
        for px in cfg.noise_px:
            ds = build_vins_sim(traj, VinsSimConfig(noise_px=float(px), duration_s=cfg.duration_s), map_seed, noise_seed)
            T_true = np.stack([ds.pose3(k).matrix() for k in range(ds.num_frames)])
            for s in (s for s in specs if s.noise_px == px):
                live = rl.log_live(ds, make_backend(s, ds, cfg.window, cfg.lm_lambda_initial,
                                                cfg.ended_tracks), log, s.name, T_true=T_true,
                                   times=ds.t_cam - ds.t_cam[0], points_world=ds.features_world)
                live_variant("vins", log, s.name, lambda: run_vins(ds, live), out)
    finally:
        log.close()
    report_logged("vins", run_index, out, save)
    return out
