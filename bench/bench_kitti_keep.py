"""Measurement: KITTI 00 FEJ (window 40) with KEEP's dense landmark prior against retired poses
(:mod:`fejgraph.keep_sparse`), in one process on the same front end.

Printed per mode: process time of the back end's steps (optimization plus marginalization, no
covariance recovery) per step (median, p95, max) and in total, the real-time factor on that CPU
time (sequence time / step CPU; the data rate is 10 Hz), the largest marginal prior (columns,
landmark columns) and, for the sparse mode, the most retired poses; then the ratios sparse /
dense and the largest difference of the online pose estimates (the two differ by where
Levenberg-Marquardt stops, not in the information).

    python bench/bench_kitti_keep.py              # all 135 frames (minutes)
    python bench/bench_kitti_keep.py --max-pose 70
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from realdata.backends import sims_backend_kit  # noqa: E402
from fejgraph.io.kitti_vo import read_kitti_vo  # noqa: E402
from fejgraph.keep_sparse import retired_keys  # noqa: E402
from realdata.kitti_frontend import kitti_front_end  # noqa: E402
from realdata.kitti_run import BackendKit, run_kitti_variant  # noqa: E402
from fejgraph.state import POINT  # noqa: E402


def run(fe, data, window: int, sparse: bool) -> dict:
    kit = sims_backend_kit()
    cpu, prior, lm_cols, retired = [], [], [], []

    def make(*a):
        b = kit.make_backend(*a)
        step = b.step

        def timed(*args):
            c = time.process_time()
            out = step(*args)
            cpu.append(time.process_time() - c)
            sm = b.smoother
            cols = [sum(p.dims) for p in sm.priors]
            prior.append(max(cols, default=0))
            lm_cols.append(max((sum(d for k, d in zip(p.keys, p.dims) if sm.state.kind(k) == POINT)
                                for p in sm.priors), default=0))
            retired.append(len(retired_keys(sm)))
            return out

        b.step = timed
        return b

    r = run_kitti_variant(fe, data, "fej", BackendKit(make, kit.stereo_obs, kit.pose_prior), window,
                          sparse_keep=sparse)
    cpu = np.asarray(cpu)
    seq = float(r.t[-1] - r.t[0]) + 0.1
    return {"T": r.T_est, "cpu": cpu, "seq": seq, "prior": max(prior), "lm": max(lm_cols), "retired": max(retired),
            "error": r.error}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-pose", type=int, default=None)
    ap.add_argument("--window", type=int, default=40)
    a = ap.parse_args()
    data = read_kitti_vo(max_pose=a.max_pose)
    fe = kitti_front_end(data)
    out = {}
    for sparse in (False, True):
        o = out[sparse] = run(fe, data, a.window, sparse)
        c = o["cpu"]
        print(f"{'sparse' if sparse else 'dense '}: {len(c)} steps, step CPU median {1e3 * np.median(c):.0f} ms, "
              f"p95 {1e3 * np.percentile(c, 95):.0f} ms, max {1e3 * c.max():.0f} ms, total {c.sum():.1f} s for "
              f"{o['seq']:.1f} s of data (CPU real-time factor {o['seq'] / c.sum():.2f}); largest prior "
              f"{o['prior']} columns ({o['lm']} on landmarks), retired poses <= {o['retired']}"
              + (f"; FAILED {o['error']}" if o["error"] else ""), flush=True)
    d, s = out[False], out[True]
    n = min(len(d["T"]), len(s["T"]))
    dp = np.linalg.norm(d["T"][:n, :3, 3] - s["T"][:n, :3, 3], axis=1).max()
    print(f"ratio sparse / dense: step CPU median {np.median(s['cpu']) / np.median(d['cpu']):.3f}, "
          f"total {s['cpu'].sum() / d['cpu'].sum():.3f}; largest online position difference {dp:.2e} m")


if __name__ == "__main__":
    main()
