"""'fejgraph gnss': GNSS/INS fixed-lag smoothing on KITTI's IMU and GPS (the gtsam wheel's files of
IMUKittiExampleGPS), every variant through fejgraph.FixedLagSmoother on the same native GTSAM factors
(ImuFactor between GPS epochs, bias random walk, GPSFactor), with GPS withheld in outages.

Variants: fej, standard, fixed (sliding window on fejgraph's core), batch (fejgraph's core that never
marginalizes: every state re-linearized at every update), lock-batch / lock-incremental (GTSAM's
BatchFixedLagSmoother / IncrementalFixedLagSmoother with their default settings). --solver qr sets
multifrontal QR for every variant (GTSAM's default is Cholesky). A variant whose
update raises is recorded with the error and the key, and the run goes on.

Writes DIR/summary.json, summary.md, runs/<variant>.npz, trajectory.png, errors.png, nis.png
(regenerate them with 'fejgraph report DIR') and, with --save FILE.rrd, a rerun recording.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fejgraph.cli._args import check_save, non_negative_int, positive_float, positive_int


def register(sub) -> argparse.ArgumentParser:
    from realdata.gnss_kitti import DEFAULT_VARIANTS, GnssConfig

    d = GnssConfig()
    p = sub.add_parser("gnss", help="GNSS/INS on KITTI's IMU and GPS: every variant, GPS outages as ground truth",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lag", type=positive_float, default=d.lag_s, metavar="S",
                   help=f"smoother lag [s] (default {d.lag_s}: 10 GPS epochs)")
    p.add_argument("--variants", default=",".join(DEFAULT_VARIANTS), metavar="V1,V2,...",
                   help=f"comma-separated variants (default: {','.join(DEFAULT_VARIANTS)})")
    p.add_argument("--outages", type=non_negative_int, default=d.n_outages, metavar="N",
                   help=f"GPS outages spread over the drive (default {d.n_outages})")
    p.add_argument("--outage-s", dest="outage_s", type=positive_float, default=d.outage_s, metavar="S",
                   help=f"length of each outage [s] (default {d.outage_s:g})")
    p.add_argument("--gps-every", dest="gps_every", type=positive_int, default=d.gps_every, metavar="K",
                   help="use every K-th GPS fix (default 1; GTSAM's example uses 10)")
    p.add_argument("--bias-walk", dest="bias_walk", choices=("example", "interval"), default=d.bias_walk,
                   help="bias random walk per epoch: the example's sqrt(samples so far) sigma (default) or "
                        "sqrt(samples in the epoch) sigma")
    p.add_argument("--solver", choices=("cholesky", "qr"), default=d.solver,
                   help="factorization of every variant: GTSAM's default Cholesky, or multifrontal QR")
    p.add_argument("--max-epochs", dest="max_epochs", type=positive_int, default=None, metavar="N",
                   help="use only the first N GPS epochs (default: the whole drive, 469)")
    p.add_argument("--out", type=Path, default=Path("results/gnss"), metavar="DIR",
                   help="results folder (default: results/gnss)")
    p.add_argument("--save", type=Path, metavar="FILE.rrd", help="also write a rerun recording (extra 'viz')")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="skip the figures")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from fejgraph.io.results import check_study_folder, write_json, write_text
    from realdata.gnss_kitti import GnssConfig, check_variants, gnss_outages, load_kitti_gnss, run_gnss_variant
    from realdata.gnss_report import (EXPERIMENT, build_summary, format_gnss_markdown, format_gnss_table,
                                               save_run, write_gnss_figures)

    variants = check_variants(args.variants.split(","))
    cfg = GnssConfig(lag_s=args.lag, n_outages=args.outages, outage_s=args.outage_s, gps_every=args.gps_every,
                     bias_walk=args.bias_walk, max_epochs=args.max_epochs, solver=args.solver)
    check_save(args)
    if args.save is not None:
        from fejgraph.viz.viewer import require_rerun

        require_rerun()  # the missing extra is reported before anything runs
    check_study_folder(args.out, EXPERIMENT)
    data = load_kitti_gnss()
    _, outages = gnss_outages(data, cfg)
    print(f"fejgraph gnss: {len(data.gps_t)} GPS fixes, {len(data.imu_t)} IMU samples, variants {','.join(variants)}, "
          f"lag {cfg.lag_s} s, outages " + (", ".join(f"[{o.start_s:.0f}, {o.end_s:.0f}) s" for o in outages) or "none")
          + f" -> {args.out}", file=sys.stderr)
    t0 = time.perf_counter()
    runs = {}
    for v in variants:
        w0 = time.perf_counter()
        r = run_gnss_variant(data, v, cfg)
        runs[v] = r
        save_run(args.out, r)
        print(f"  {v}: {r.status}, {r.t.size} updates, {time.perf_counter() - w0:.1f} s", file=sys.stderr, flush=True)
    summary = build_summary(runs, outages, cfg.to_dict())
    write_json(Path(args.out) / "summary.json", summary)
    write_text(Path(args.out) / "summary.md", format_gnss_markdown(summary))
    if args.figures:
        write_gnss_figures(args.out, runs, summary["config"]["outages"])
    if args.save is not None:
        from realdata.gnss_rerun import log_gnss_runs

        log_gnss_runs(args.save, runs)
    print(format_gnss_table(summary), end="")
    print(f"\nwrote {args.out}/summary.json, summary.md, runs/*.npz"
          + (", figures" if args.figures else "") + (f", {args.save}" if args.save else "")
          + f" ({time.perf_counter() - t0:.1f} s wall)")
    return 0
