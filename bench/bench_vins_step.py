"""Step-time benchmark on the simulated VINS: our FEJ KEEP smoother against LOCK.

On one simulated VINS data set (the UDel Gore trajectory,
packaged as ``fejgraph.data`` ``gore``, ``sims.vins.build_vins_sim`` with the given
duration and seeds), runs in one process, one after the other,

- our back end: ``fejgraph.backends.vins.SmootherVinsBackend`` (FEJ, KEEP policy by default),
  ``fejgraph.engine.Smoother`` on GTSAM's native factors;
- LOCK: GTSAM's ``BatchFixedLagSmoother`` (LM, GTSAM's default parameters) with the
  matching lag (``fejgraph.backends.gtsam_vins.LockBatchVinsBackend``; ``--lock incremental``
  for ``IncrementalFixedLagSmoother``),

both with the same ``WindowSchedule(window, clones)`` and each behind the shared VINS
front end (``sims.vins_run.run_vins``). Printed: the median step time (optimization +
marginalization, no covariance recovery: what ``backend.step`` returns) over the steps
with a full window, and the ratio ours / LOCK (target <= 1.0). Both run in the same
process on the same machine, so the ratio holds under load; the absolute times do not.
The same medians in process CPU time (``time.process_time`` around each ``step``) are
printed too. With ``--repeats R`` the back ends run R times each, alternating, and the
medians pool all runs (on a shared machine the load drifts between runs).

    python bench/bench_vins_step.py --duration 30 --seed 0 [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from fejgraph import data
from sims.trajectory import SplineTrajectory
from sims.vins import VinsSimConfig, build_vins_sim
from fejgraph.backends.gtsam_vins import LockBatchVinsBackend, LockIncrementalVinsBackend
from fejgraph.backends.vins import SmootherVinsBackend, VinsCamera, WindowSchedule
from sims.vins_run import run_vins

GORE = "gore"  # a packaged data set name (fejgraph.data) or a TUM file


class CpuTimed:
    """Wraps a back end; records the process CPU time [ms] of each ``step`` (the wall time is what step returns)."""

    def __init__(self, backend):
        self.backend = backend
        self.cpu_ms: list[float] = []

    def step(self, *args, **kwargs):
        c0 = time.process_time()
        ms = self.backend.step(*args, **kwargs)
        self.cpu_ms.append((time.process_time() - c0) * 1e3)
        return ms

    def __getattr__(self, name):
        return getattr(self.backend, name)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds (default 30)")
    ap.add_argument("--seed", type=int, default=0, help="noise seed (the map seed is --map-seed)")
    ap.add_argument("--map-seed", type=int, default=1)
    ap.add_argument("--trajectory", default=GORE, help="TUM trajectory file or a packaged name (default: gore, UDel Gore)")
    ap.add_argument("--window", type=int, default=10, help="clones kept after each marginalization")
    ap.add_argument("--clones", type=int, default=3, help="clones marginalized together")
    ap.add_argument("--policies", default="keep", help="our policies to time, comma-separated (keep, marg, drop)")
    ap.add_argument("--variant", default="fej", choices=["fej", "standard"])
    ap.add_argument("--lock", default="batch", choices=["batch", "incremental"])
    ap.add_argument("--repeats", type=int, default=1, help="runs of each back end, alternating (medians pooled)")
    args = ap.parse_args(argv)

    traj = SplineTrajectory.from_tum(data.resolve(args.trajectory))
    ds = build_vins_sim(traj, VinsSimConfig(duration_s=args.duration), map_seed=args.map_seed, noise_seed=args.seed)
    cam = VinsCamera.from_dataset(ds)
    sched = WindowSchedule(args.window, args.clones)
    n = ds.num_frames
    full = slice(args.window + args.clones, None)
    print(f"# VINS sim, {os.path.basename(args.trajectory)}, {args.duration:.0f} s, {n} frames, "
          f"WindowSchedule({args.window}, {args.clones}), seeds map {args.map_seed} noise {args.seed}; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")

    lock_name = f"LOCK ({args.lock})"
    names = [f"{args.variant.upper()} {pol.upper()}" for pol in args.policies.split(",")]
    wall_ms: dict[str, list] = {k: [] for k in names + [lock_name]}
    cpu_ms: dict[str, list] = {k: [] for k in names + [lock_name]}
    def timed(rep: int, name: str, backend) -> None:
        be = CpuTimed(backend)
        t0 = time.perf_counter()
        rec = run_vins(ds, be)
        wall = time.perf_counter() - t0
        wall_ms[name].append(rec.step_ms[full])
        cpu_ms[name].append(np.asarray(be.cpu_ms)[full])
        lm = getattr(getattr(be, "stats", None), "lm_iterations", None)  # ours only
        iters = f"LM iterations/step {lm / n:.2f}   " if lm is not None else ""
        print(f"[{rep + 1}/{args.repeats}] {name:16s} median {np.median(rec.step_ms[full]):8.2f} ms   "
              f"p95 {np.percentile(rec.step_ms[full], 95):8.2f} ms   CPU median {np.median(cpu_ms[name][-1]):8.2f} ms   "
              f"{iters}(run {wall:.1f} s incl. front end, covariance)")

    for rep in range(args.repeats):  # ours and LOCK alternate, so that a change in the machine's load hits both
        for pol, name in zip(args.policies.split(","), names):
            timed(rep, name, SmootherVinsBackend(args.variant, pol, cam, sched))
        timed(rep, lock_name, LockBatchVinsBackend(cam, sched) if args.lock == "batch"
              else LockIncrementalVinsBackend(cam, sched))

    med = {k: float(np.median(np.concatenate(v))) for k, v in wall_ms.items()}
    cmed = {k: float(np.median(np.concatenate(v))) for k, v in cpu_ms.items()}
    print(f"\nmedian step time (optimization + marginalization, steps >= {full.start}, {args.repeats} run(s) each):")
    for k in names + [lock_name]:
        print(f"  {k:16s} {med[k]:8.2f} ms   CPU {cmed[k]:8.2f} ms")
    print("ratio of median step time:")
    for name in names:
        per_rep = " ".join(f"{np.median(a) / np.median(b):.3f}" for a, b in zip(wall_ms[name], wall_ms[lock_name]))
        print(f"  {name} / {lock_name} = {med[name] / med[lock_name]:.3f}   (target <= 1.0)   "
              f"CPU time: {cmed[name] / cmed[lock_name]:.3f}" + (f"   per run: {per_rep}" if args.repeats > 1 else ""))

if __name__ == "__main__":
    main()
