"""'fejgraph kitti': every VO variant on KITTI 00's real stereo measurements (the gtsam wheel's files),
compared with the full bundle adjustment (realdata.kitti_run).

Writes DIR/summary.json (per variant: ate_pos_m = RMS distance to the BA, ate_rot_deg, alignment,
rpe, final distance, elevation drift, NEES against the BA, wall_s, realtime_factor at 10 Hz,
gated_fraction), DIR/trajectories/*.tum, trajectories.png, errors.png and nees.png, and prints
the table. The back ends are those of the VO room study (sims): our smoother for fej / standard /
fixed / batch (KEEP policy), GTSAM's fixed-lag smoothers for lock-batch / lock-incremental.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fejgraph.cli._args import finite_float, positive_int

DEFAULT_VARIANTS = "fej,standard,fixed,batch,lock-batch,lock-incremental"


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("kitti", help="KITTI 00 stereo VO: every variant against the full BA",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variants", default=DEFAULT_VARIANTS, metavar="V1,V2,...",
                   help=f"comma-separated variants (default: {DEFAULT_VARIANTS})")
    p.add_argument("--out", type=Path, default=Path("results/kitti"), metavar="DIR",
                   help="results folder (default: results/kitti)")
    p.add_argument("--max-pose", dest="max_pose", type=int, default=None, metavar="N",
                   help="use only poses with id <= N (default: all 135 poses, ids 0..153)")
    p.add_argument("--window", type=positive_int, default=40, metavar="POSES",
                   help="sliding-window size in poses (default: 40)")
    p.add_argument("--batch-backend", dest="batch_backend", choices=("smoother", "isam2"), default="smoother",
                   help="BATCH as our LM over all states (default) or GTSAM iSAM2 relinearizing everything")
    p.add_argument("--min-disparity", dest="min_disparity", type=finite_float, default=1.0, metavar="PX",
                   help="disparity gate [px] (default: 1)")
    p.add_argument("--chi2-level", dest="chi2_level", type=finite_float, default=0.99, metavar="P",
                   help="chi-square gate level, 3 dof (default: 0.99)")
    p.add_argument("--dense-keep", dest="sparse_keep", action="store_false",
                   help="KEEP's marginal prior dense over the landmarks (default: leaving poses retired, "
                        "fejgraph.engine.marginalize.keep_retire: the same information, no dense prior)")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="skip the figures")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from fejgraph.cli.main import CliError
    from fejgraph.io.kitti_vo import read_kitti_vo
    from fejgraph.io.results import check_study_folder
    from fejgraph.validation import parse_names
    from realdata.kitti_frontend import KittiFrontEndParams
    from realdata.kitti_run import VARIANTS, format_kitti_table, run_kitti

    variants = parse_names(args.variants, VARIANTS, "variant", CliError)
    fe = KittiFrontEndParams(min_disparity_px=args.min_disparity, chi2_level=args.chi2_level)
    check_study_folder(args.out, "kitti")  # before anything is computed
    t0 = time.perf_counter()
    data = read_kitti_vo(max_pose=args.max_pose)
    print(f"fejgraph kitti: {len(data.poses)} poses, {len(data.factors)} stereo rows, variants {','.join(variants)}, "
          f"window {args.window} -> {args.out}", file=sys.stderr)
    summary = run_kitti(data, variants, args.out, args.window, fe, figures=args.figures,
                        log=lambda s: print(s, file=sys.stderr, flush=True), sparse_keep=args.sparse_keep,
                        batch_backend=args.batch_backend)
    summary["config"]["batch_backend"] = args.batch_backend
    from realdata.report import write_json

    write_json(Path(args.out) / "summary.json", summary)
    print(format_kitti_table(summary), end="")
    print(f"\nwrote {args.out}/summary.json, trajectories/*.tum and figures ({time.perf_counter() - t0:.1f} s wall)")
    return 0
