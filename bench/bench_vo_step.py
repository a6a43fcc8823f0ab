"""Step-time benchmark on the stereo VO room: FEJ against GTSAM's fixed-lag smoothers.

Runs FEJ, GTSAM's BatchFixedLagSmoother and IncrementalFixedLagSmoother (LOCK) and
the BATCH reference on the same measurements in one process and prints the median
step time (optimization + marginalization, no covariance recovery) as ratios, plus
the step time early and late in the run to show FEJ's cost stays flat while
BATCH's grows.

    python bench/bench_vo_step.py --duration 60 --seed 0
"""
from __future__ import annotations

import argparse
import os
import platform

import numpy as np

from fejgraph.variants import Variant
from fejgraph.backends.factory import make_vo_backend
from sims.vo_room import VoRoomConfig, build_vo_room
from sims.vo_run import run_vo


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--camera", default="stereo", choices=["stereo", "mono"])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--variants", default="fej,lock-batch,lock-incremental,batch")
    args = ap.parse_args(argv)
    ds = build_vo_room(VoRoomConfig(camera=args.camera, duration_s=args.duration), args.seed, args.seed)
    n = ds.n_frames
    print(f"# {args.camera} VO room, {args.duration:.0f} s, {n} frames, window {args.window}; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    steps = {}
    for name in args.variants.split(","):
        v = Variant.parse(name)
        rec = run_vo(ds, make_vo_backend(v, ds.camera_model, args.camera == "mono", args.window))
        steps[name] = rec.step_ms
        full = slice(args.window, None)
        print(f"{name:18s} median {np.median(rec.step_ms[full]):8.2f} ms   p95 {np.percentile(rec.step_ms[full], 95):8.2f} ms"
              f"   (steps with a full window)")
    q = max(1, n // 6)
    early, late = slice(args.window, args.window + q), slice(n - q, n)
    print("\nratios of median step time (full window):")
    base = np.median(steps["fej"][args.window:]) if "fej" in steps else None
    for name, s in steps.items():
        if base is not None and name != "fej":
            print(f"  fej / {name:18s} = {base / np.median(s[args.window:]):.3f}")
    print("\nearly vs late median step time [ms] (first and last sixth after the window fills):")
    for name, s in steps.items():
        print(f"  {name:18s} early {np.median(s[early]):8.2f}   late {np.median(s[late]):8.2f}   "
              f"late/early {np.median(s[late]) / np.median(s[early]):.2f}")


if __name__ == "__main__":
    main()
