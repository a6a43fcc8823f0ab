"""Equivalence check for speed work: the same short runs before and after a change give the same estimates.

Runs, on fixed seeds, the Gore VINS sim with our FEJ smoother (KEEP, MARG, DROP;
``WindowSchedule(10, 3)``) and the stereo VO room with the core FEJ back end and the
``FixedLagSmoother`` API back end (window 40), and saves each run's latest-clone poses,
covariances and LM iteration count (``save``), or compares them with a saved file
(``cmp``): max relative pose difference, max per-step relative Frobenius difference of the
covariance, LM iterations before -> after. Run ``save`` on the old code (e.g. a
``git worktree`` of the old commit with ``PYTHONPATH`` pointing at it) and ``cmp`` on the new.

    python bench/compare_estimates.py save results/before.pkl --duration 10
    python bench/compare_estimates.py cmp results/before.pkl --duration 10

Expected for a pure speed change: poses to ~1e-11 relative and identical iteration counts.
DROP's covariance is far more sensitive (its normal equations lose the information on global
position and yaw, see ``fejgraph.covariance.covariance_by_elimination``): a mere change of summation
order moves it by up to ~1e-4 relative after 20 s.
"""
from __future__ import annotations

import argparse
import os
import pickle
import sys
import time

import numpy as np

from fejgraph.fixed_lag import FixedLagSmoother
from fejgraph import data
from fejgraph.io.results import atomic_write
from fejgraph.gtsam_smoothers import make_lm_params
from fejgraph.variants import Variant
from sims.trajectory import SplineTrajectory
from sims.vins import VinsSimConfig, build_vins_sim
from fejgraph.backends.vins import SmootherVinsBackend, VinsCamera, WindowSchedule
from sims.vins_run import run_vins
from sims.vo_room import VoRoomConfig, build_vo_room
from fejgraph.backends.vo import SmootherVoBackend
from sims.vo_run import run_vo

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_fixed_lag_api import FixedLagApiBackend  # noqa: E402

GORE = data.path("gore")


def runs(duration: float, policies=("keep", "marg", "drop"), vo: bool = True) -> dict:
    out = {}
    ds = build_vins_sim(SplineTrajectory.from_tum(GORE), VinsSimConfig(duration_s=duration), map_seed=1, noise_seed=2)
    for pol in policies:
        be = SmootherVinsBackend("fej", pol, VinsCamera.from_dataset(ds), WindowSchedule(10, 3))
        t0 = time.process_time()
        rec = run_vins(ds, be)
        print(f"vins {pol}: {time.process_time() - t0:.1f} s CPU (incl. front end, covariance), "
              f"median step {np.median(rec.step_ms):.1f} ms, LM iterations {be.stats.lm_iterations}")
        out[f"vins_{pol}"] = (rec.T_est, rec.P, be.stats.lm_iterations)
    if vo:
        vds = build_vo_room(VoRoomConfig(camera="stereo", duration_s=duration), 0, 0)
        for name, be in (("vo_core", SmootherVoBackend(Variant.FEJ, vds.camera_model, mono=False, window=40)),
                         ("vo_api", FixedLagApiBackend(vds.camera_model, 40,
                                                       FixedLagSmoother(39.5, make_lm_params(), variant=Variant.FEJ)))):
            t0 = time.process_time()
            rec = run_vo(vds, be)
            print(f"{name}: {time.process_time() - t0:.1f} s CPU, median step {np.median(rec.step_ms[40:]):.2f} ms")
            out[name] = (rec.T_est, rec.P, 0)
    return out


def compare(ref: dict, new: dict) -> None:
    for k in new:
        if k not in ref:
            continue
        (T0, P0, i0), (T1, P1, i1) = ref[k], new[k]
        dT = np.max(np.abs(T1 - T0)) / max(np.max(np.abs(T0)), 1e-300)
        dP = max(np.linalg.norm(P1[i] - P0[i]) / np.linalg.norm(P0[i]) for i in range(len(P0)) if np.linalg.norm(P0[i]) > 0)
        print(f"{k:10s} max rel dT {dT:.2e}   max per-step rel ||dP|| {dP:.2e}   LM iterations {i0} -> {i1}")


def main(argv=None) -> None:
    from sims.vins_experiment import limit_blas_threads

    limit_blas_threads(1)  # OpenBLAS's own threads make the small solves erratic on a shared machine
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["save", "cmp"])
    ap.add_argument("path")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--policies", default="keep,marg,drop")
    ap.add_argument("--no-vo", action="store_true")
    args = ap.parse_args(argv)
    out = runs(args.duration, tuple(args.policies.split(",")), not args.no_vo)
    if args.mode == "save":
        atomic_write(args.path, lambda f: pickle.dump(out, f), binary=True)
    else:
        with open(args.path, "rb") as f:
            compare(pickle.load(f), out)


if __name__ == "__main__":
    main()
