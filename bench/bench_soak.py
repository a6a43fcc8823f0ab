"""Soak benchmark: a long simulated stereo VO run with FEJ; memory and step time stay flat.

Runs the stereo VO room for ``--duration`` seconds (default 600 s = 3,000 frames at 5 Hz) with the FEJ
smoother (KEEP policy, ``--window`` poses) and prints, for the first minute after the window is full and
for the last minute:

- peak resident memory (max of the process's current RSS, ``/proc/self/statm``, sampled after every step)
  and its ratio last / first (target within 10 %);
- median step time (optimization + marginalization, as in every other benchmark) and its ratio, in
  wall time and in this process's CPU time (``time.process_time``: insensitive to other jobs on the
  machine, which a shared 2-core box has), and the CPU time per Levenberg-Marquardt iteration (the
  first minute needs more iterations per step, about 4.6 against 4.1 later, while the window's
  estimate settles: the per-iteration cost is the one that would reveal growth);
- the sizes that must stay bounded when states leave: active keys, stored first estimates, kernel
  factors, native factors, marginal priors and their rows, state-array capacity per kind; and the one
  that grows by design (the set of marginalized keys, kept to reject late factors on them).

    OPENBLAS_NUM_THREADS=1 python bench/bench_soak.py                 # 10 min simulated, 3,000 frames
    OPENBLAS_NUM_THREADS=1 python bench/bench_soak.py --duration 120  # 2 min simulated

The machine line reports the load average: step times are wall-clock and depend on what else runs.
"""
from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import time

import numpy as np

from fejgraph.variants import Variant
from sims.vo_room import VoRoomConfig, build_vo_room
from fejgraph.backends.vo import SmootherVoBackend
from sims.vo_run import run_vo

_PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    """Current resident set size [MB] (Linux ``/proc/self/statm``; ``ru_maxrss`` elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * _PAGE / 2**20
    except OSError:  # pragma: no cover - not Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def sizes(sm) -> dict:
    st = sm.state
    return {
        "keys": len(st.slot),
        "first_estimates": int(sum(a.has_fe.sum() for a in st._arr.values())),
        "factors": int(sum(len(g) for g in sm.groups.values())),
        "native": len(sm.native),
        "priors": len(sm.priors),
        "prior_rows": int(sum(len(p.b) for p in sm.priors)),
        "capacity": {k: len(a.used) for k, a in st._arr.items()},
        "marginalized": len(sm.marginalized),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds (5 Hz stereo)")
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--minute", type=float, default=60.0, help="length of the compared periods [s]")
    args = ap.parse_args(argv)

    ds = build_vo_room(VoRoomConfig(camera="stereo", duration_s=args.duration, window=args.window), args.seed, args.seed)
    n, rate = ds.n_frames, ds.config.frame_rate_hz
    per = int(round(args.minute * rate))
    if n - args.window < 2 * per:
        per = (n - args.window) // 2
        print(f"# run too short for two {args.minute:g} s periods: comparing {per / rate:g} s periods", file=sys.stderr)
    first, last = slice(args.window, args.window + per), slice(n - per, n)
    print(f"# soak: stereo VO room, FEJ, {args.duration:g} s = {n} frames, window {args.window}, seed {args.seed}; "
          f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}", flush=True)

    backend = SmootherVoBackend(Variant.FEJ, ds.camera_model, False, args.window)
    rss, cpu_ms, iters, opt_cpu = np.zeros(n), np.zeros(n), np.ones(n), np.zeros(n)
    optimize = backend.smoother.optimize
    frame = [0]

    def counted():
        c0 = time.process_time()
        r = optimize()
        opt_cpu[frame[0]], iters[frame[0]] = (time.process_time() - c0) * 1e3, max(r.iterations, 1)
        return r

    backend.smoother.optimize = counted
    snap: dict[int, dict] = {}
    step = backend.step
    t_start = time.perf_counter()

    def measured(k, *a, **kw):
        c0 = time.process_time()
        frame[0] = k
        ms = step(k, *a, **kw)
        cpu_ms[k] = (time.process_time() - c0) * 1e3
        rss[k] = rss_mb()
        if k in (first.start, first.stop - 1, last.start, n - 1):
            snap[k] = sizes(backend.smoother)
        if k % 500 == 0:
            print(f"  frame {k:5d}/{n}  rss {rss[k]:7.1f} MB  step {ms:6.1f} ms  "
                  f"({time.perf_counter() - t_start:5.0f} s wall)", file=sys.stderr, flush=True)
        return ms

    backend.step = measured
    rec = run_vo(ds, backend)
    wall = time.perf_counter() - t_start

    out = {
        "frames": n, "wall_s": wall,
        "rss_first_mb": float(rss[first].max()), "rss_last_mb": float(rss[last].max()),
        "step_first_ms": float(np.median(rec.step_ms[first])), "step_last_ms": float(np.median(rec.step_ms[last])),
        "ru_maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "cpu_first_ms": float(np.median(cpu_ms[first])), "cpu_last_ms": float(np.median(cpu_ms[last])),
    }
    out["cpu_ratio"] = out["cpu_last_ms"] / out["cpu_first_ms"]
    per = opt_cpu / iters
    out.update(iter_first_ms=float(np.median(per[first])), iter_last_ms=float(np.median(per[last])),
               iters_first=float(iters[first].mean()), iters_last=float(iters[last].mean()))
    out["iter_ratio"] = out["iter_last_ms"] / out["iter_first_ms"]
    out["rss_ratio"] = out["rss_last_mb"] / out["rss_first_mb"]
    out["step_ratio"] = out["step_last_ms"] / out["step_first_ms"]
    t = rec.t
    print(f"\nfirst full-window period: frames {first.start}-{first.stop - 1} (t = {t[first.start]:.0f}-{t[first.stop - 1]:.0f} s)")
    print(f"last period:              frames {last.start}-{n - 1} (t = {t[last.start]:.0f}-{t[n - 1]:.0f} s)")
    print(f"peak RSS      first {out['rss_first_mb']:8.1f} MB   last {out['rss_last_mb']:8.1f} MB   "
          f"last/first {out['rss_ratio']:.3f}   (process peak ru_maxrss {out['ru_maxrss_mb']:.1f} MB)")
    print(f"median step   first {out['step_first_ms']:8.2f} ms   last {out['step_last_ms']:8.2f} ms   "
          f"last/first {out['step_ratio']:.3f}")
    print(f"median CPU    first {out['cpu_first_ms']:8.2f} ms   last {out['cpu_last_ms']:8.2f} ms   "
          f"last/first {out['cpu_ratio']:.3f}   (process time of the step)")
    print(f"CPU per LM it first {out['iter_first_ms']:8.2f} ms   last {out['iter_last_ms']:8.2f} ms   "
          f"last/first {out['iter_ratio']:.3f}   (iterations per step {out['iters_first']:.2f} / {out['iters_last']:.2f})")
    print(f"p95 step      first {np.percentile(rec.step_ms[first], 95):8.2f} ms   last {np.percentile(rec.step_ms[last], 95):8.2f} ms")
    print("\nsmoother contents (after the step of the frame):")
    for k in sorted(snap):
        print(f"  frame {k:5d}: {snap[k]}")
    ok = abs(out["rss_ratio"] - 1) <= 0.10 and abs(out["step_ratio"] - 1) <= 0.10
    ok_cpu = abs(out["rss_ratio"] - 1) <= 0.10 and abs(out["cpu_ratio"] - 1) <= 0.10
    ok_it = abs(out["rss_ratio"] - 1) <= 0.10 and abs(out["iter_ratio"] - 1) <= 0.10
    print(f"\nwithin 10 % (RSS and step time): wall {'yes' if ok else 'NO'}, CPU {'yes' if ok_cpu else 'NO'}, "
          f"CPU per LM iteration {'yes' if ok_it else 'NO'}   (wall {wall:.0f} s, "
          f"rejected: disparity {int(rec.extras['rejected_disparity'])}, depth {int(rec.extras['rejected_depth'])})")
    return out


if __name__ == "__main__":
    main()
