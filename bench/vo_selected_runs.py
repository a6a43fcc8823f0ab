"""Chosen runs of a VO sweep, by run index, into a folder that ``bench/compare_runs.py`` reads.

Runs ``sims.vo_experiment.vo_task`` for each index with the sweep's seeds (``run_seeds(seed, k)``),
so run ``k`` here is run ``k`` of ``fejgraph vo --seed SEED``: used to spot-check runs of a sweep
(e.g. one made by an earlier version) without re-running the whole sweep.

    python bench/vo_selected_runs.py --runs 5,8 --variants fej --duration 60 --out results/spot
    python bench/compare_runs.py results/spot results/vo-stereo-60s-engine
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from fejgraph.io.results import run_path, write_run
from fejgraph.metrics import RunRecord
from sims.montecarlo.seeds import run_seeds
from sims.vo_experiment import vo_task


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", required=True, help="comma-separated run indices")
    ap.add_argument("--camera", default="stereo", choices=("stereo", "mono"))
    ap.add_argument("--variants", default="fej")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    out = Path(a.out)
    for k in (int(x) for x in a.runs.split(",")):
        m, s = run_seeds(a.seed, k)
        t0, c0 = time.perf_counter(), time.process_time()
        res = vo_task(k, m, s, camera=a.camera, duration_s=a.duration, variants=a.variants.split(","),
                      window=a.window)
        for v, rec in res.items():
            if isinstance(rec, RunRecord):
                rec.run_index, rec.map_seed, rec.noise_seed = k, m, s
                path = run_path(out, v, k)
                path.parent.mkdir(parents=True, exist_ok=True)
                write_run(path, rec, k)
            else:
                print(f"run {k} {v} failed: {rec.error}\n{rec.traceback}")
        print(f"run {k}: {time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU")


if __name__ == "__main__":
    main()
