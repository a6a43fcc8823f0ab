"""The engine's Schur path with bulk camera factors against GTSAM's elimination, one process.

On one VO room run (stereo or mono) or one simulated VINS run (Gore), the same measurements go
through two back ends in turn: our smoother (``fejgraph.engine.Smoother``, the core of
``fejgraph.FixedLagSmoother``) with the Schur path switched off (GTSAM's multifrontal elimination
and ``Marginals``), and with it (``fejgraph.engine.schur``, ``fejgraph.engine.camera_batch``). Printed per back end:
process CPU time of the whole run (front end included, the same for all), the median step wall
time, the mean 6-dof pose NEES, and for the Schur path the largest difference of the latest-pose
estimates and covariances from the engine without it (the same arithmetic up to round-off).

    python bench/bench_engine_schur.py --study vo --camera stereo --duration 30 --variants fej,standard
    python bench/bench_engine_schur.py --study vins --duration 15
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from fejgraph.metrics import nees, pose_errors

NAMES = ("engine-graph", "engine-schur")


def _vo_backends(args):
    from fejgraph.variants import Variant
    from fejgraph.backends.factory import make_vo_backend
    from sims.vo_room import VoRoomConfig, build_vo_room
    from sims.vo_run import run_vo

    ds = build_vo_room(VoRoomConfig(camera=args.camera, duration_s=args.duration), args.seed, args.seed)
    for v in args.variants.split(","):
        for name in NAMES:
            be = make_vo_backend(Variant.parse(v), ds.camera_model, args.camera == "mono", args.window, "lm")
            be.core.schur = name == "engine-schur"
            yield v, name, lambda be=be: run_vo(ds, be, seed=args.seed)


def _vins_backends(args):
    from fejgraph import data
    from sims.trajectory import SplineTrajectory
    from sims.vins import VinsSimConfig, build_vins_sim
    from fejgraph.backends.vins import SmootherVinsBackend, VinsCamera, WindowSchedule
    from sims.vins_run import run_vins

    traj = SplineTrajectory.from_tum(data.resolve("gore"))
    ds = build_vins_sim(traj, VinsSimConfig(duration_s=args.duration), map_seed=1, noise_seed=args.seed)
    cam = VinsCamera.from_dataset(ds)
    for v in args.variants.split(","):
        for name in NAMES:
            be = SmootherVinsBackend(v, args.policy, cam, WindowSchedule(10, 3))
            be.core.schur = name == "engine-schur"
            yield v, name, lambda be=be: run_vins(ds, be)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", choices=["vo", "vins"], default="vo")
    ap.add_argument("--camera", choices=["stereo", "mono"], default="stereo", help="VO camera")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--window", type=int, default=40, help="VO window (poses)")
    ap.add_argument("--policy", default="keep", help="VINS policy")
    ap.add_argument("--variants", default="fej,standard")
    args = ap.parse_args(argv)
    what = f"{args.camera} VO room" if args.study == "vo" else f"VINS Gore, policy {args.policy}, WindowSchedule(10, 3)"
    print(f"# {what}, {args.duration:.0f} s, seed {args.seed}; {platform.machine()}, {os.cpu_count()} cores, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    print(f"{'variant':9s} {'back end':13s} {'CPU s':>7s} {'step ms':>8s} {'mean NEES':>10s}  Schur vs GTSAM elimination")
    runs = {}
    gen = _vo_backends(args) if args.study == "vo" else _vins_backends(args)
    for v, name, run in gen:
        t = time.process_time()
        rec = run()
        cpu = time.process_time() - t
        runs[(v, name)] = rec
        ne = float(np.nanmean(nees(pose_errors(rec.T_est, rec.T_true), rec.P)))
        diff = ""
        if name == "engine-schur":
            ref = runs[(v, "engine-graph")]
            diff = (f"max |dT| {np.abs(rec.T_est - ref.T_est).max():.2e}, "
                    f"max |dP| / max |P| {np.abs(rec.P - ref.P).max() / np.abs(ref.P).max():.2e}")
        print(f"{v:9s} {name:13s} {cpu:7.2f} {np.median(rec.step_ms):8.1f} {ne:10.4f}  {diff}", flush=True)


if __name__ == "__main__":
    main()
