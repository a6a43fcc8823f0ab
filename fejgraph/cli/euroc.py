"""'fejgraph euroc': EuRoC V1_01 visual-inertial odometry (the gtsam wheel's eqvio_processed_30s.csv)
scored against a ground truth (realdata.euroc_run).

Writes DIR/summary.json (per variant and policy: ate_pos_m after position+yaw alignment, the SE(3)
ATE, ate_rot_deg, rpe, wall_s, realtime_factor, gated_fraction), DIR/trajectories/*.tum,
trajectories.png and errors.png, and prints the table. Variant 'eqvio' is GTSAM's equivariant
filter replayed as GTSAM's EqVIOFilterExample does (no policy; positions only). The smoother
variants run on the VIO front end of realdata.euroc_vio (initialization from the
resting first second, zero-velocity updates until take-off, DLT feature initialization, a
chi-square gate; window 10 clones, 1 marginalized per frame): fej, standard and fixed (our
smoother, once per policy; fixed holds each marginalization's Markov blanket at its value then),
lock-batch and lock-incremental (GTSAM's fixed-lag smoothers) and batch (iSAM2 over the whole
history), all with no policy.

'--rerun' streams each run to the rerun viewer as soon as it is scored (extra 'viz'), '--save
FILE.rrd' writes that recording instead: per associated frame (time lines 'step', 't'), the
ground truth and every variant's position after position+yaw alignment (world/truth/...,
world/estimate/<variant>[/<policy>]/trajectory, position) and its position error
(metrics/<key>/pos_err_m, rot_err_deg). The smoothers' window and landmarks are not logged here.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fejgraph.cli._args import check_save, positive_float

def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("euroc", help="EuRoC V1_01 VIO against ground truth (fej, standard, fixed, lock, batch smoothers; eqvio peer)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--gt", type=Path, default=None, metavar="PATH",
                   help="ground truth of the IMU body, TUM layout (default: the packaged V1_01_easy ground truth, "
                        "fejgraph.data 'euroc-v1_01-gt')")
    p.add_argument("--gt-format", dest="gt_format", choices=("tum", "euroc"), default="tum",
                   help="layout of --gt: TUM (default) or EuRoC's state_groundtruth_estimate0/data.csv")
    p.add_argument("--data", type=Path, default=None, metavar="CSV",
                   help="replay CSV (default: the gtsam wheel's eqvio_processed_30s.csv)")
    p.add_argument("--variants", default="eqvio", metavar="V1,V2,...", help="comma-separated variants (default: eqvio)")
    p.add_argument("--policies", default="keep", metavar="P1,P2,...",
                   help="marginalization policies for the smoother variants, of keep, drop, marg, cklam (default: keep)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="SECONDS",
                   help="use only the first SECONDS of the data (default: all of it)")
    p.add_argument("--out", type=Path, default=Path("results/euroc"), metavar="DIR",
                   help="results folder (default: results/euroc)")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="skip the figures")
    p.add_argument("--rerun", action="store_true",
                   help="stream each scored run (aligned trajectory, ground truth, errors) to the rerun viewer "
                        "(extra 'viz')")
    p.add_argument("--save", type=Path, metavar="FILE.rrd",
                   help="write that recording to FILE.rrd instead of opening a viewer (implies --rerun)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from fejgraph.cli.main import CliError
    from fejgraph.io.eqvio_csv import read_eqvio_csv
    from fejgraph.io.results import check_study_folder
    from fejgraph.io.trajectory import read_euroc_csv, read_tum
    from realdata import euroc_run as er

    try:
        variants = er.parse_names(args.variants, er.euroc_variant_names(), "variant")
        policies = er.parse_names(args.policies, er.POLICIES, "policy")
    except er.VariantNotAvailable as exc:
        raise CliError(str(exc)) from None
    missing = [v for v in variants if v not in er.available_euroc_variants()]
    if missing:
        raise CliError(f"variant(s) {', '.join(missing)} not available on EuRoC (not registered: "
                       f"realdata.euroc_vio.register_euroc_vio_variants did not run); "
                       f"available now: {', '.join(er.available_euroc_variants())}")
    if args.gt is None:
        from fejgraph.data import path as data_path

        args.gt = data_path("euroc-v1_01-gt")
    if not args.gt.is_file():
        raise CliError(f"--gt {args.gt}: no such file")
    check_study_folder(args.out, "euroc")  # before anything is computed
    check_save(args)
    t0 = time.perf_counter()
    gt = read_tum(args.gt) if args.gt_format == "tum" else read_euroc_csv(args.gt)
    data = read_eqvio_csv(args.data, max_duration=args.duration)
    er.check_ground_truth(data, gt, f"--gt {args.gt}")  # before anything runs
    print(f"fejgraph euroc: {len(data.imu)} IMU samples, {len(data.frames)} frames, variants {','.join(variants)}, "
          f"policies {','.join(policies)} -> {args.out}", file=sys.stderr)
    rlog, on_result = None, None
    if args.rerun or args.save:
        from fejgraph.cli.view import _rerun_log

        rl = _rerun_log()
        rlog = rl.RerunLogger(rl.open_recording(args.save, spawn=args.save is None, recording_id="euroc"))
        on_result = lambda key, res, ser: rl.log_aligned_run(rlog, key, ser, gt.stamps, data.t0)  # noqa: E731
    try:
        summary = er.run_euroc(data, gt, variants, policies, args.out, figures=args.figures,
                               log=lambda s: print(s, file=sys.stderr, flush=True), on_result=on_result,
                               gt_label=f"--gt {args.gt}")
    finally:
        if rlog is not None:
            rlog.close()
    if rlog is not None:
        steps = ", ".join(f"{k} {rlog.steps_logged(k)}" for k in summary["results"])
        print(f"fejgraph euroc: --rerun: logged {steps} steps{f' to {args.save}' if args.save else ''}",
              file=sys.stderr)
    print(er.format_euroc_table(summary), end="")
    print(f"\nwrote {args.out}/summary.json, trajectories/*.tum and figures ({time.perf_counter() - t0:.1f} s wall)")
    return 0
