"""Measurement: a stereo VO Monte-Carlo sweep on ``--workers 2`` against ``--workers 1``.

Runs the same sweep (:func:`sims.vo_experiment.run_vo_study`, same seeds, same variants)
twice in this process, first on one local worker process, then on ``--workers`` processes,
each into a fresh temporary folder, and prints both wall times and their ratio
(target: speed-up >= 1.7 with 2 workers on a 2-core machine that is otherwise idle). It
also checks that both sweeps wrote the same summary (runs are independent of the pool).

    python bench/bench_workers.py --runs 20 --duration 10 --workers 2
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

from sims.vo_experiment import VoStudyConfig, run_vo_study


def _sweep(out: str, args, workers: int) -> tuple[float, dict]:
    t0 = time.perf_counter()
    cfg = VoStudyConfig("stereo", duration_s=args.duration, variants=args.variants, window=args.window)
    summary = run_vo_study(cfg, runs=args.runs, seed=args.seed, out_dir=out, workers=workers, progress=False)
    return time.perf_counter() - t0, summary


def _rows(summary: dict) -> str:
    """The accuracy and consistency figures of every variant (timings differ between sweeps)."""
    return json.dumps({v: {k: x for k, x in e.items() if "_ms" not in k} for v, e in summary["variants"].items()},
                      sort_keys=True, default=str)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--variants", default="fej,standard")
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2, help="workers of the compared sweep")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; "
          f"{args.runs} runs x {args.duration:g} s, variants {args.variants}")
    with tempfile.TemporaryDirectory() as d1, tempfile.TemporaryDirectory() as d2:
        t1, s1 = _sweep(d1, args, 1)
        print(f"workers 1: {t1:.1f} s wall")
        tn, sn = _sweep(d2, args, args.workers)
        print(f"workers {args.workers}: {tn:.1f} s wall")
    same = _rows(s1) == _rows(sn)
    print(f"speed-up workers {args.workers} / workers 1: {t1 / tn:.2f} (target >= 1.7 for 2 workers); "
          f"same summary: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
