"""'fejgraph view DIR': replay a saved run of a results folder in the rerun viewer (extra 'viz').

Wraps fejgraph.viz.viewer.log_results_dir. Logs run K (default 0) of every variant in
DIR/runs (or only --variant V) on the time lines 'step' and 't': true and estimated
trajectories, the latest pose's 3-sigma position ellipsoid, and the NEES, position-error,
rotation-error and step-time series (entity paths world/..., metrics/<variant>/...).
Opens a viewer, or with '--save FILE.rrd' writes the recording instead (view it later with
'rerun FILE.rrd'). The live view of a running study ('fejgraph vo --rerun') also shows the
window, first estimates, marginalized clones and landmarks, which saved runs do not hold.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fejgraph.cli._args import check_save, non_negative_int


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("view", help="replay a saved run in the rerun viewer (or save a .rrd recording)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dir", type=Path, metavar="DIR", help="results folder (with runs/<variant>/run_<k>.npz)")
    p.add_argument("--variant", metavar="V1,V2,...", help="comma-separated variants (default: every one in DIR/runs)")
    p.add_argument("--run", type=non_negative_int, default=0, metavar="K", help="run index (default: %(default)s)")
    p.add_argument("--save", type=Path, metavar="FILE.rrd", help="write the recording to FILE.rrd instead of opening a viewer")
    p.set_defaults(func=run)
    return p


def _rerun_log():
    from fejgraph.cli.main import CliError
    from fejgraph.viz import viewer
    from fejgraph.viz.viewer import require_rerun

    try:
        require_rerun()
    except viewer.RerunUnavailableError as exc:
        raise CliError(str(exc)) from None
    return viewer


def run(args: argparse.Namespace) -> int:
    from fejgraph.cli.main import CliError

    rl = _rerun_log()
    if not args.dir.is_dir():
        raise CliError(f"{args.dir} is not a folder")
    check_save(args)
    variants = [v.strip() for v in args.variant.split(",") if v.strip()] if args.variant else None
    res = rl.log_results_dir(args.dir, variants, args.run, args.save)
    steps = ", ".join(f"{v} {n}" for v, n in res.steps.items())
    where = f"wrote {res.save}" if res.save else "sent to the rerun viewer"
    print(f"fejgraph view: run {res.run} of {args.dir} ({steps} steps) {where}", file=sys.stderr)
    return 0


def record_live_vo(settings: dict, variants, save: Path | None = None, run_index: int = 0) -> dict:
    """The hook behind 'fejgraph vo --rerun [--save FILE.rrd]': run ``run_index`` of the study
    (its seeds from :func:`sims.montecarlo.run_seeds`, so it is the same run as
    ``runs/<variant>/run_<k>.npz``) once more in this process, every variant on the same
    measurements, logging each step live (:func:`fejgraph.viz.viewer.log_live`): to a spawned
    viewer, or to ``save``. ``settings`` holds ``camera, seed, duration_s, window, batch_backend``
    and optionally ``room`` (other :class:`~sims.vo_room.VoRoomConfig` fields), ``fixed_definition``
    and ``landmark_exit``.

    Returns ``{variant: steps logged}``; a variant that fails is reported on stderr and skipped.
    """
    from sims.montecarlo import run_seeds
    from fejgraph.backends.factory import make_vo_backend
    from sims.vo_experiment import parse_variants
    from sims.vo_room import VoRoomConfig, build_vo_room
    from sims.vo_run import run_vo

    rl = _rerun_log()
    s = settings
    map_seed, noise_seed = run_seeds(int(s["seed"]), run_index)
    ds = build_vo_room(VoRoomConfig(camera=s["camera"], duration_s=s["duration_s"], window=s["window"],
                                    **(s.get("room") or {})), map_seed, noise_seed)
    log = rl.RerunLogger(rl.open_recording(save, spawn=save is None, recording_id=f"vo-run{run_index}"))
    out = {}
    try:
        for v in parse_variants(variants):
            backend = make_vo_backend(v, ds.camera_model, s["camera"] == "mono", s["window"],
                                      s.get("batch_backend", "lm"), s.get("fixed_definition", "blanket"),
                                      s.get("landmark_exit", "last-observer"))
            live_variant("vo", log, v.value, lambda: run_vo(ds, rl.log_live(ds, backend, log, v.value)), out)
    finally:
        log.close()
    report_logged("vo", run_index, out, save)
    return out


def live_variant(command: str, log, name: str, run, out: dict) -> None:
    """``run()`` one variant of a live recording; ``out[name]`` its steps logged. A variant that
    raises is reported on stderr (one line) and the others go on."""
    try:
        run()
    except Exception as exc:  # noqa: BLE001 - one variant failing must not stop the others
        print(f"fejgraph {command}: --rerun: {name} failed: {' '.join(str(exc).split())}", file=sys.stderr)
    out[name] = log.steps_logged(name)


def report_logged(command: str, run_index: int, out: dict, save) -> None:
    """The closing line of a live recording on stderr: the run and each variant's steps logged."""
    print(f"fejgraph {command}: --rerun: run {run_index} logged ({', '.join(f'{k} {n}' for k, n in out.items())} "
          f"steps){f' to {save}' if save else ''}", file=sys.stderr)
