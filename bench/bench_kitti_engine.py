"""Measurement: KITTI 00 FEJ (window 40) on our smoother, in one process on the same front end.

``fejgraph.engine.Smoother`` (the core of ``fejgraph.FixedLagSmoother``: Schur path on the landmarks,
``GenericStereoFactor3D`` in bulk) with KEEP by retired poses
(:func:`fejgraph.engine.marginalize.keep_retire`); ``--dense-keep`` adds a run with KEEP's dense
landmark prior (slow: use a short prefix). Printed per run: process time of the back end's steps
(optimization, marginalization and the latest pose's covariance where the back end takes it inside the
step, its median printed apart) per step (median, p95, max) and in total,
the wall time of the steps against the sequence time (10 Hz; the real-time factor is sequence time /
wall time), the largest marginal prior (columns, landmark
columns), the most retired poses, and the largest difference of the online positions from the first run.

    python bench/bench_kitti_engine.py --max-pose 200     # all 135 frames (ids 0..153)
    python bench/bench_kitti_engine.py --max-pose 30 --window 10 --dense-keep
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from fejgraph.io.kitti_vo import read_kitti_vo  # noqa: E402
from realdata.kitti_frontend import kitti_front_end  # noqa: E402
from realdata.kitti_run import kitti_backend, run_kitti_variant  # noqa: E402


def _prior_stats(sm) -> tuple[int, int, int]:
    """(largest prior columns, of them on landmarks, retired poses)."""
    from fejgraph.engine.marginalize import retired_keys

    cols = [(sum(sm.dims[k] for k in sm.slot_keys[i]),
             sum(sm.dims[k] for k in sm.slot_keys[i] if sm.dims[k] == 3)) for i in sm.prior_slots]
    return max((c for c, _ in cols), default=0), max((p for _, p in cols), default=0), len(retired_keys(sm))


def run(fe, data, window: int, sparse: bool) -> dict:
    cpu, wall, stats, cov = [], [], [], []
    acc = [0.0]

    def make(*a):
        b = kitti_backend(*a)
        step = b.step
        sm = b.smoother
        covariance = getattr(sm, "covariance", None)

        def timed_cov(*args, **kw):      # the covariance recovery taken inside a step
            c = time.process_time()
            try:
                return covariance(*args, **kw)
            finally:
                acc[0] += time.process_time() - c

        def timed(*args):
            acc[0] = 0.0
            c, w = time.process_time(), time.perf_counter()
            out = step(*args)
            cpu.append(time.process_time() - c)
            wall.append(time.perf_counter() - w)
            cov.append(acc[0])
            stats.append(_prior_stats(b.smoother))
            return out

        if covariance is not None:
            sm.covariance = timed_cov
        b.step = timed
        return b

    r = run_kitti_variant(fe, data, "fej", window, sparse_keep=sparse, make_backend=make)
    s = np.array(stats).reshape(-1, 3)
    return {"T": r.T_est, "cpu": np.asarray(cpu), "cov": np.asarray(cov), "wall": np.asarray(wall), "seq": float(r.t[-1] - r.t[0]) + 0.1,
            "cov_cpu": (r.wall_total_s, r.cpu_s), "stats": s.max(axis=0) if len(s) else (0, 0, 0), "error": r.error,
            "run": r}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-pose", type=int, default=None)
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--dense-keep", action="store_true", help="also a run with KEEP's dense landmark prior")
    a = ap.parse_args()
    data = read_kitti_vo(max_pose=a.max_pose)
    fe = kitti_front_end(data)
    first = None
    for sparse in [True] + ([False] if a.dense_keep else []):
        o = run(fe, data, a.window, sparse)
        c, w = o["cpu"], o["wall"]
        name = "FEJ, KEEP by retired poses" if sparse else "FEJ, dense KEEP"
        diff = ""
        if first is None:
            first = (name, o["T"])
        else:
            n = min(len(first[1]), len(o["T"]))
            diff = (f"; online positions vs {first[0]} <= "
                    f"{np.linalg.norm(first[1][:n, :3, 3] - o['T'][:n, :3, 3], axis=1).max():.2e} m")
        print(f"{name}: {len(c)} steps, step CPU median {1e3 * np.median(c):.0f} ms (covariance recovery in the step "
              f"{1e3 * np.median(o['cov']):.0f} ms), p95 {1e3 * np.percentile(c, 95):.0f} "
              f"ms, max {1e3 * c.max():.0f} ms, total {c.sum():.1f} s; step wall total {w.sum():.1f} s for {o['seq']:.1f} s "
              f"of data (real-time factor {o['seq'] / w.sum():.2f} wall, {o['seq'] / c.sum():.2f} CPU); largest prior "
              f"{o['stats'][0]} columns ({o['stats'][1]} on landmarks), retired poses <= {o['stats'][2]}" + diff
              + (f"; FAILED {o['error']}" if o["error"] else ""), flush=True)


if __name__ == "__main__":
    main()
