"""Outlier benchmark: stereo VO with 5 % outliers, FEJ with gating and a robust kernel.

Every Monte-Carlo run simulates the VO room twice from the same seeds, without and with outliers
(``VoRoomConfig.outlier_fraction``: the inlier noise is identical, see :mod:`sims.vo_room`), and runs:

- ``clean``            outlier-free data, plain FEJ (no gate, Gaussian factors): the reference;
- ``clean_gated``      outlier-free data, FEJ with the chi-square gate and the robust kernel
                       (what the protection costs when there is nothing to protect against);
- ``outliers_gated``   5 % outliers, FEJ with the gate (``--gate``, chi-square level) and the robust
                       kernel (``--robust``) on the vision factors;
- ``outliers_plain``   5 % outliers, plain FEJ (``--plain``; expected to fail or diverge).

It prints ANEES (6 dof; target [5, 7.5]) with the 95 % chi-square band for the run count, RMSE of
orientation and position and their ratio to ``clean`` (target within 20 %), and the gate's counts
(outliers injected into measurements of tracked landmarks, rejected by the gate, and accepted).
Runs go through :func:`sims.montecarlo.run_sweep` (seeds, failures recorded with tracebacks).

    OPENBLAS_NUM_THREADS=1 python bench/bench_outliers.py --runs 4 --duration 60
"""
from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np
from gtsam.symbol_shorthand import L, X

from fejgraph.metrics import chi2_band
from fejgraph.variants import Variant
from sims.montecarlo import call_variant, load_runs, run_sweep

CONFIGS = ("clean", "clean_gated", "outliers_gated", "outliers_plain")


def _run(ds, gate_prob, robust, window):
    from fejgraph.backends.vo import SmootherVoBackend
    from sims.vo_run import FrontEndParams, run_vo

    backend = SmootherVoBackend(Variant.FEJ, ds.camera_model, False, window, robust=robust)
    flags = {(int(X(k)), int(L(t))): bool(o) for k, f in enumerate(ds.frames) for t, o in zip(f.track_ids, f.outlier)}
    count = {"accepted": 0, "offered": 0}
    step = backend.step

    def spy(k, pose_key, guess, new_landmarks, measurements):
        for m in measurements:
            if hasattr(m, "landmark_key"):
                count["accepted"] += flags.get((int(m.pose_key), int(m.landmark_key)), False)
        return step(k, pose_key, guess, new_landmarks, measurements)

    backend.step = spy
    rec = run_vo(ds, backend, FrontEndParams(gate_prob=gate_prob))
    rec.extras["outliers_injected"] = np.array(sum(int(f.outlier.sum()) for f in ds.frames))
    rec.extras["outliers_accepted"] = np.array(count["accepted"])
    return rec


def outlier_task(run_index: int, map_seed: int, noise_seed: int, *, duration_s: float, fraction: float,
                 gate_prob: float, robust: str, window: int, configs: tuple) -> dict:
    """One run of every configuration on the same seeds (picklable for the process pool)."""
    from sims.vo_room import VoRoomConfig, build_vo_room

    cfg = VoRoomConfig(camera="stereo", duration_s=duration_s, window=window)
    clean = build_vo_room(cfg, map_seed, noise_seed)
    dirty = build_vo_room(VoRoomConfig(camera="stereo", duration_s=duration_s, window=window,
                                       outlier_fraction=fraction), map_seed, noise_seed)
    setups = {"clean": (clean, None, None), "clean_gated": (clean, gate_prob, robust),
              "outliers_gated": (dirty, gate_prob, robust), "outliers_plain": (dirty, None, None)}
    return {name: call_variant(_run, *setups[name], window) for name in configs}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--fraction", type=float, default=0.05)
    ap.add_argument("--gate", type=float, default=0.999, help="chi-square gate level")
    ap.add_argument("--robust", default="huber", choices=["huber", "cauchy"])
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--plain", action="store_true", help="also run plain FEJ on the corrupted data")
    ap.add_argument("--out", default=None, help="results folder (default: a temporary one)")
    args = ap.parse_args(argv)
    configs = tuple(c for c in CONFIGS if c != "outliers_plain" or args.plain)
    out = args.out or tempfile.mkdtemp(prefix="bench_outliers_")
    print(f"# stereo VO room, {args.runs} runs x {args.duration:g} s, {100 * args.fraction:g} % outliers, gate "
          f"chi2 {args.gate}, robust {args.robust}, window {args.window}, seed {args.seed}; {platform.machine()}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; results in {out}", flush=True)
    t0 = time.perf_counter()
    params = {"duration_s": args.duration, "fraction": args.fraction, "gate_prob": args.gate, "robust": args.robust,
              "window": args.window, "configs": configs}
    res = run_sweep(outlier_task, out, variants=list(configs), n_runs=args.runs, seed=args.seed, params=params,
                    workers=args.workers, progress=False, overwrite=True, config={"bench": "outliers"})
    summ = res.summary["variants"]
    runs = load_runs(out)
    ref = summ.get("clean", {})
    n_steps = len(runs["clean"][0].t) if runs.get("clean") else 0
    print(f"\n{'config':16s} {'ANEES':>7s} {'rot':>6s} {'pos':>6s} {'RMSE rot deg':>13s} {'ratio':>6s} "
          f"{'RMSE pos m':>11s} {'ratio':>6s} {'ok/failed':>9s}  gate: rejected / outliers injected / accepted")
    for name in configs:
        s = summ[name]
        if s["anees"] is None:
            print(f"{name:16s} {'--':>7s}  all runs failed: {res.failures.get(name)}")
            continue
        rr = s["rmse_rot_deg"] / ref["rmse_rot_deg"] if ref.get("rmse_rot_deg") else np.nan
        rp = s["rmse_pos_m"] / ref["rmse_pos_m"] if ref.get("rmse_pos_m") else np.nan
        ex = [r.extras for r in runs.get(name, [])]
        gate = (f"{np.mean([int(e['rejected_gate']) for e in ex]):7.0f} / {np.mean([int(e['outliers_injected']) for e in ex]):6.0f}"
                f" / {np.mean([int(e['outliers_accepted']) for e in ex]):5.1f}")
        print(f"{name:16s} {s['anees']:7.2f} {s['anees_rot']:6.2f} {s['anees_pos']:6.2f} {s['rmse_rot_deg']:13.3f} "
              f"{rr:6.3f} {s['rmse_pos_m']:11.3f} {rp:6.3f} {s['runs_ok']:>4d}/{s['runs_failed']:<4d}  {gate}")
    lo, hi = chi2_band(6, max(1, len(runs.get("clean", []))), 0.95)
    print(f"\nANEES 95 % band for {len(runs.get('clean', []))} runs (6 dof): [{lo:.2f}, {hi:.2f}]; "
          f"{n_steps} steps per run; wall {time.perf_counter() - t0:.0f} s")
    og = summ.get("outliers_gated", {})
    if og.get("anees") is not None and ref.get("anees") is not None:
        ok = (5.0 <= og["anees"] <= 7.5 and og["rmse_rot_deg"] <= 1.2 * ref["rmse_rot_deg"]
              and og["rmse_pos_m"] <= 1.2 * ref["rmse_pos_m"])
        print(f"targets (outliers_gated: ANEES in [5, 7.5], RMSE within 20 % of clean): {'met' if ok else 'NOT met'}")
    for name, ks in res.failures.items():
        if ks:
            print(f"failures {name}: runs {ks} (tracebacks in {out}/runs/{name}/run_*.failed.json)")
    return summ


if __name__ == "__main__":
    main()
