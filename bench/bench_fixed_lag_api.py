"""Measurement: fejgraph.FixedLagSmoother driven only through GTSAM's fixed-lag API.

On the stereo VO room (``sims.vo_room``), the front end of ``sims.vo_run.run_vo`` feeds a
back end that builds GTSAM's native factors (``GenericStereoFactor3D``, ``PriorFactorPose3``,
via ``fejgraph.backends.factors.GtsamFactorBuilder``) and calls only
``FixedLagSmoother.update(graph, values, stamps)``, ``calculateEstimatePose3``/``Point3`` and
``marginalCovariance``, exactly as it would call ``gtsam.BatchFixedLagSmoother`` (integer
step stamps, lag ``window - 0.5``, landmarks re-stamped when observed). Printed:

- ANEES (6 dof, one run) of this API run against the core FEJ variant
  (``fejgraph.backends.vo.SmootherVoBackend``, KEEP policy) on the same measurements, as a ratio
  (target: within 2 %);
- the median step time (``update`` only: optimization plus marginalization) of the
  *same calls* replayed, in one process, into a fresh ``FixedLagSmoother`` and into
  ``gtsam.BatchFixedLagSmoother`` with the same LM parameters, as a ratio (target <= 1.0),
  over the steps with a full window.

    python bench/bench_fixed_lag_api.py --duration 60 --seed 0
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import gtsam
import numpy as np

from fejgraph.engine.lm import LMSettings
from fejgraph.fixed_lag import FixedLagSmoother
from fejgraph.gtsam_smoothers import make_lm_params
from fejgraph.metrics import summarize_runs
from fejgraph.variants import Variant
from fejgraph.backends.factors import GtsamFactorBuilder, observed_landmarks
from sims.vo_room import VoRoomConfig, build_vo_room
from fejgraph.backends.vo import SmootherVoBackend
from sims.vo_run import run_vo


#: ``--params core``: 10 LM iterations, absolute tolerance 1e-10, damping up to 1e10
CORE_LM = LMSettings(max_iterations=10, absolute_error_tol=1e-10, lambda_upper_bound=1e10)


class FixedLagApiBackend:
    """A VO back end that talks to a smoother only through GTSAM's fixed-lag API; records its calls."""

    def __init__(self, camera_model, window: int, smoother):
        self.factors = GtsamFactorBuilder(camera_model)
        self.smoother = smoother
        self.window = window
        self.calls: list[tuple] = []

    def step(self, k, pose_key, pose_guess, new_landmarks, measurements) -> float:
        graph = self.factors.graph(measurements)
        values = gtsam.Values()
        values.insert(pose_key, pose_guess)
        for lk, p in new_landmarks.items():
            values.insert(lk, gtsam.Point3(*np.asarray(p, float)))
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        stamps[pose_key] = float(k)
        for lk in set(new_landmarks) | observed_landmarks(measurements):
            stamps[lk] = float(k)
        self.calls.append((graph, values, stamps))
        t0 = time.perf_counter()
        self.smoother.update(graph, values, stamps)
        return (time.perf_counter() - t0) * 1e3

    def pose(self, key):
        return self.smoother.calculateEstimatePose3(key)

    def point(self, key):
        return np.asarray(self.smoother.calculateEstimatePoint3(key))   # MarginalizedKeyError once it left

    def covariance(self, key):
        return self.smoother.marginalCovariance(key)


def replay(smoother, calls) -> np.ndarray:
    """Wall time [ms] of each ``update`` when ``calls`` are replayed into ``smoother``."""
    out = np.zeros(len(calls))
    for i, (graph, values, stamps) in enumerate(calls):
        t0 = time.perf_counter()
        smoother.update(graph, values, stamps)
        out[i] = (time.perf_counter() - t0) * 1e3
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--seed", type=int, default=0, help="map and noise seed")
    ap.add_argument("--window", type=int, default=40, help="poses in the window (lag = window - 0.5 steps)")
    ap.add_argument("--params", choices=["gtsam", "core"], default="gtsam",
                    help="LM settings of the API run: GTSAM's defaults (as a drop-in user would pass them to "
                         "both smoothers) or CORE_LM (the study smoother's iteration cap and lambda schedule)")
    args = ap.parse_args(argv)
    ds = build_vo_room(VoRoomConfig(camera="stereo", duration_s=args.duration), args.seed, args.seed)
    cam, W, lag = ds.camera_model, args.window, args.window - 0.5
    lm = make_lm_params()
    api_params = lm if args.params == "gtsam" else CORE_LM
    print(f"# stereo VO room, {args.duration:.0f} s, {ds.n_frames} frames, window {W}, seed {args.seed}, "
          f"API params: {args.params}; {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")

    core = run_vo(ds, SmootherVoBackend(Variant.FEJ, cam, mono=False, window=W))
    api_backend = FixedLagApiBackend(cam, W, FixedLagSmoother(lag, api_params, variant=Variant.FEJ))
    api = run_vo(ds, api_backend)
    s_core, s_api = summarize_runs([core]), summarize_runs([api])
    calls = api_backend.calls

    t_gtsam = replay(gtsam.BatchFixedLagSmoother(lag, lm), calls)
    t_ours = replay(FixedLagSmoother(lag, api_params, variant=Variant.FEJ), calls)
    full = slice(W, None)
    med_ours, med_gtsam = float(np.median(t_ours[full])), float(np.median(t_gtsam[full]))

    print(f"\n{'':28s}{'ANEES':>8s}{'rot':>8s}{'pos':>8s}{'RMSE rot deg':>14s}{'RMSE pos m':>12s}")
    for name, s in (("core FEJ (SmootherVoBackend)", s_core), ("FixedLagSmoother API", s_api)):
        print(f"{name:28s}{s['anees']:8.3f}{s['anees_rot']:8.3f}{s['anees_pos']:8.3f}"
              f"{s['rmse_rot_deg']:14.4f}{s['rmse_pos_m']:12.4f}")
    print(f"\nANEES ratio API / core FEJ = {s_api['anees'] / s_core['anees']:.4f}   (target within 2 %: 0.98 .. 1.02)")
    print(f"median update time, same {len(calls)} calls replayed (steps >= {W}): "
          f"FixedLagSmoother {med_ours:.2f} ms, gtsam.BatchFixedLagSmoother {med_gtsam:.2f} ms")
    print(f"step-time ratio FixedLagSmoother / gtsam.BatchFixedLagSmoother = {med_ours / med_gtsam:.3f}   (target <= 1.0)")
    print(f"p95: {np.percentile(t_ours[full], 95):.2f} ms vs {np.percentile(t_gtsam[full], 95):.2f} ms; "
          f"in the run itself the API's median update was {np.median(api.step_ms[full]):.2f} ms, "
          f"the core FEJ step {np.median(core.step_ms[full]):.2f} ms")


if __name__ == "__main__":
    main()
