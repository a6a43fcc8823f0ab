"""GTSAM's own Python examples as fixed-lag smoothing: fejgraph against GTSAM's two smoothers.

Each port (:mod:`sims.gtsam_ports`: ``Pose2ISAM2Example``, ``Pose3ISAM2Example``,
``VisualISAM2Example``, ``ImuFactorISAM2Example``, ``IMUKittiExampleGPS``,
``CombinedImuFactorExample``, with the example's own factors, values and noise models; and
``ImuFactorISAM2Example_X1deferred``, the one deviation: ``X(1)`` inserted with its first
factor, since BFLS rejects a value no factor touches) is replayed, in this one process and on identical steps, into

- ``BFLS``: ``gtsam.BatchFixedLagSmoother(lag, lm)``;
- ``IFLS``: ``gtsam.IncrementalFixedLagSmoother(lag, <the example's own ISAM2Params>)``;
- ``fejgraph FEJ`` (and with ``--standard`` ``fejgraph STANDARD``):
  ``fejgraph.FixedLagSmoother(lag, lm, variant)``,

with the same ``gtsam.LevenbergMarquardtParams`` ``lm`` for BFLS and fejgraph: GTSAM's
defaults, ``relativeErrorTol = absoluteErrorTol = --lm-tol`` (default 1e-5, GTSAM's). Use
``--lm-tol 1e-10`` to compare optima rather than stopping points when the two LM loops differ
(at 1e-5, an LM damping with ``lambda diag(H)`` stopped 0.2 from BFLS on
``CombinedImuFactorExample``). When a smoother fails (an exception other than a
``TypeError``), it is run again with multifrontal QR (``BFLS[QR]``, ``IFLS[QR]``,
``fejgraph FEJ[QR]``: ``lm`` with ``linearSolverType = MULTIFRONTAL_QR``), and a fejgraph
``[QR]`` row is compared with ``BFLS[QR]``. One BLAS thread: ``OPENBLAS_NUM_THREADS=1`` and
the like are set below before numpy is imported (GTSAM's wheel links no BLAS and no TBB); with
``--native-blas`` they are not, and what is measured is fejgraph's own cap inside ``update``.

Printed per port and smoother: status (``ok``, ``refused at step k: ...`` for a ``TypeError``,
``failed at step k: ...`` otherwise), median and p95 ``update`` process CPU time (per step the minimum
over ``--repeat`` runs, so a second run drops first-call costs such as JIT compilation;
``calculateEstimate`` not included; the repeats of a port's smoothers interleaved), the mean LM iterations per update (``getIterations()``;
IFLS reports 1: iSAM2 takes one Gauss-Newton step per update), fejgraph's median ratio against
BFLS on the same solver where that got at least as far, else against the reference BFLS
(``BFLS`` if it completed, else ``BFLS[QR]``), and against IFLS (likewise); and the max
estimate difference against that BFLS (inf-norm of the local coordinates over the
keys both hold) up to and including the first update that marginalizes (target 1e-6) and
after it (informative: FEJ and GTSAM's linearization of the marginal differ by design).

    python bench/bench_gtsam_ports.py                 # all ports, 100 steps, lag 10 states, 2 runs each
    python bench/bench_gtsam_ports.py --quick         # under a minute
    python bench/bench_gtsam_ports.py --ports Pose2ISAM2Example --lag 6 --steps 300 --repeat 5
    python bench/bench_gtsam_ports.py --save before.json ...; python bench/bench_gtsam_ports.py --compare before.json ...

``--save FILE`` writes every fejgraph row's per-step estimates (:mod:`sims.gtsam_ports.saved`);
``--compare FILE`` prints, per fejgraph row, the max difference of its per-step estimates against
those saved (another branch's, after marginalization too), over the steps both completed.
"""
from __future__ import annotations

import os
import sys

NATIVE_BLAS = "--native-blas" in sys.argv       # leave the process's BLAS threads alone (read before numpy loads)
if not NATIVE_BLAS:
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_var] = "1"
os.environ.setdefault("MPLBACKEND", "Agg")      # CombinedImuFactorExample's constructor opens a figure

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import gtsam  # noqa: E402
import numpy as np  # noqa: E402

from fejgraph.blas_threads import limit_blas_threads  # noqa: E402
from fejgraph.fixed_lag import FixedLagSmoother  # noqa: E402
from fejgraph.variants import Variant  # noqa: E402
from sims.gtsam_ports import PORTS, build_port, first_marginalization  # noqa: E402
from sims.gtsam_ports.replay import Replay, compare, replay  # noqa: E402
from sims.gtsam_ports.saved import estimates_difference, load_estimates, save_estimates  # noqa: E402

TARGET_PRE = 1e-6


def lm_params(tol: float, qr: bool = False) -> gtsam.LevenbergMarquardtParams:
    lm = gtsam.LevenbergMarquardtParams()
    lm.setRelativeErrorTol(tol)
    lm.setAbsoluteErrorTol(tol)
    if qr:
        lm.setLinearSolverType("MULTIFRONTAL_QR")
    return lm


def isam2_qr(make_params) -> gtsam.ISAM2Params:
    p = make_params()
    p.setFactorization("QR")
    return p


def timed(makers: dict, steps, repeat: int) -> dict:
    """Each smoother's first run (estimates, status), then ``repeat - 1`` more runs of all of them in
    turn (interleaved, so a load spike on the machine falls on every smoother alike); per step the
    minimum time over the runs."""
    runs = {name: replay(make, steps) for name, make in makers.items()}
    times = {name: [r.times_ms] for name, r in runs.items()}
    for _ in range(repeat - 1):
        for name, make in makers.items():
            again = replay(make, steps, keep_estimates=False)
            if len(again.times_ms) == len(runs[name].times_ms):
                times[name].append(again.times_ms)
    for name, r in runs.items():
        if len(r.times_ms):
            r.times_ms = np.min(np.vstack(times[name]), axis=0)
    return runs


def run_port(port, args) -> dict:
    """Every smoother on ``port``; a GTSAM-solver failure (not a refusal) adds the same smoother on QR,
    and a BFLS[QR] to compare a fejgraph[QR] with."""
    lm, lm_qr = lm_params(args.lm_tol), lm_params(args.lm_tol, qr=True)
    variants = [Variant.FEJ] + ([Variant.STANDARD] if args.standard else [])

    def fej(v, p):
        return lambda: FixedLagSmoother(port.lag, p, variant=v)

    makers = {"BFLS": lambda: gtsam.BatchFixedLagSmoother(port.lag, lm),
              "IFLS": lambda: gtsam.IncrementalFixedLagSmoother(port.lag, port.isam2_params())}
    makers.update({f"fejgraph {v.name}": fej(v, lm) for v in variants})
    runs: dict[str, Replay] = timed(makers, port.steps, args.repeat)
    failed = {n for n, r in runs.items() if r.status.startswith("failed")}
    fej_failed = [v for v in variants if f"fejgraph {v.name}" in failed]
    more = {}
    if "BFLS" in failed or fej_failed:
        more["BFLS[QR]"] = lambda: gtsam.BatchFixedLagSmoother(port.lag, lm_qr)
    for v in fej_failed:
        more[f"fejgraph {v.name}[QR]"] = fej(v, lm_qr)
    if "IFLS" in failed:
        qr = isam2_qr(port.isam2_params)
        more["IFLS[QR]"] = lambda: gtsam.IncrementalFixedLagSmoother(port.lag, qr)
    runs.update(timed(more, port.steps, args.repeat))
    order = ["BFLS", "BFLS[QR]", "IFLS", "IFLS[QR]"] + [f"fejgraph {v.name}{q}" for v in variants for q in ("", "[QR]")]
    return {n: runs[n] for n in order if n in runs}


def reference(runs: dict, prefix: str, prefer: str | None = None) -> str | None:
    """``prefer`` if it completed, else the first of ``prefix``, ``prefix[QR]`` that completed, else
    the one that got furthest."""
    names = [n for n in (prefix, f"{prefix}[QR]") if n in runs]
    done = [n for n in names if runs[n].completed]
    if prefer in done:
        return prefer
    if done:
        return done[0]
    got = [n for n in names if len(runs[n].times_ms)]
    return max(got, key=lambda n: len(runs[n].times_ms)) if got else None


def _ms(x) -> str:
    return f"{x:9.3f}" if np.isfinite(x) else "        -"


def _ratio(a: Replay, b: Replay | None) -> str:
    if b is None or not len(a.times_ms) or not len(b.times_ms):
        return "      -"
    n = min(len(a.times_ms), len(b.times_ms))
    return f"{np.median(a.times_ms[:n]) / np.median(b.times_ms[:n]):6.2f}x"


def _diff(x: float) -> str:
    return f"{x:10.2e}" if np.isfinite(x) else "         -"


def report_port(port, runs: dict, build_s: float) -> list[dict]:
    k_m = first_marginalization(port.steps, port.lag)
    print(f"\n== {port.name}: {len(port.steps)} steps (example: {port.example_steps}), lag {port.lag_steps} states "
          f"= {port.lag:.4g} s, first marginalization at step {k_m}; steps built in {build_s:.2f} s")
    print(f"   port: {port.notes}")
    b_ref, i_ref = reference(runs, "BFLS"), reference(runs, "IFLS")
    print(f"   reference BFLS: {b_ref or 'none completed a step'} (for a fejgraph row: the BFLS on the same solver "
          f"where it got as far); "
          f"reference IFLS: {i_ref or 'none completed a step'}")
    print(f"   {'smoother':<22} {'median ms':>9} {'p95 ms':>9} {'iter':>5} {'/BFLS':>7} {'/IFLS':>7} {'pre-marg':>10} "
          f"{'post-marg':>10}  status")
    rows = []
    for name, r in runs.items():
        med = float(np.median(r.times_ms)) if len(r.times_ms) else float("nan")
        p95 = float(np.percentile(r.times_ms, 95)) if len(r.times_ms) else float("nan")
        is_fej = name.startswith("fejgraph")
        same = "BFLS[QR]" if name.endswith("[QR]") else "BFLS"     # same solver, if it got as far
        ref = ((same if same in runs and len(runs[same].times_ms) >= len(r.times_ms) else b_ref)
               if is_fej else b_ref)
        pre, post = (compare(runs[ref], r, port.steps, port.lag) if ref and name != ref
                     else (float("nan"), float("nan")))
        rb = _ratio(r, runs[ref] if ref else None) if is_fej else "      -"
        ri = _ratio(r, runs[i_ref] if i_ref else None) if is_fej else "      -"
        status = r.status
        it = f"{np.mean(r.iterations):5.1f}" if len(r.iterations) else "    -"
        print(f"   {name:<22} {_ms(med)} {_ms(p95)} {it} {rb:>7} {ri:>7} {_diff(pre)} {_diff(post)}  {status}")
        rows.append(dict(port=port.name, smoother=name, median=med, p95=p95, ratio_bfls=rb.strip(),
                         ratio_ifls=ri.strip(), pre=pre, post=post, status=status))
    return rows


def summary(rows: list[dict]) -> None:
    print("\n== summary (fejgraph rows; pre-marg target 1e-6 against the reference BFLS)")
    print(f"   {'port':<34} {'smoother':<22} {'/BFLS':>7} {'/IFLS':>7} {'pre-marg':>10}  verdict")
    for r in rows:
        if not r["smoother"].startswith("fejgraph"):
            continue
        if not r["status"].startswith("ok"):
            verdict = r["status"].split(":")[0]
        elif not np.isfinite(r["pre"]):
            verdict = "no BFLS to compare"
        else:
            verdict = "pre-marg OK" if r["pre"] <= TARGET_PRE else "pre-marg ABOVE 1e-6"
        print(f"   {r['port']:<34} {r['smoother']:<22} {r['ratio_bfls']:>7} {r['ratio_ifls']:>7} "
              f"{_diff(r['pre'])}  {verdict}")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ports", default=",".join(PORTS), help="comma-separated subset of: " + ", ".join(PORTS))
    ap.add_argument("--steps", type=int, default=100, help="updates per port (cap; IMUKittiExampleGPS has 448)")
    ap.add_argument("--lag", type=int, default=10, help="states kept in the window (lag = (N - 0.5) periods)")
    ap.add_argument("--repeat", type=int, default=2, help="runs per smoother; per step the fastest is kept")
    ap.add_argument("--seed", type=int, default=0, help="seed of the ports that draw noise")
    ap.add_argument("--lm-tol", type=float, default=1e-5,
                    help="LM relative and absolute error tolerance (GTSAM's default 1e-5)")
    ap.add_argument("--standard", action="store_true", help="also run fejgraph's STANDARD variant")
    ap.add_argument("--quick", action="store_true", help="25 steps, lag 6, one run: under a minute")
    ap.add_argument("--native-blas", action="store_true",
                    help="do not set OPENBLAS_NUM_THREADS=1 nor cap BLAS threads (fejgraph's own cap inside update only)")
    ap.add_argument("--save", metavar="FILE", help="write the fejgraph rows' per-step estimates to FILE (JSON)")
    ap.add_argument("--compare", metavar="FILE", help="compare the fejgraph rows' per-step estimates with FILE's")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.lag, args.repeat = 25, 6, 1
    names = [n.strip() for n in args.ports.split(",") if n.strip()]
    unknown = [n for n in names if n not in PORTS]
    if unknown or not names:
        ap.error(f"unknown port(s) {', '.join(unknown) or '(none given)'}; known: {', '.join(PORTS)}")
    if args.steps < 1 or args.lag < 1 or args.repeat < 1:
        ap.error("--steps, --lag and --repeat must be >= 1")
    if not args.lm_tol > 0:
        ap.error("--lm-tol must be > 0")
    args.ports = names
    if args.compare:
        try:
            args.compare_data = load_estimates(args.compare)
        except (OSError, ValueError) as exc:
            ap.error(f"--compare {args.compare}: {exc}")
    return args


def compare_saved(saved: dict, estimates: dict, source: str) -> None:
    print(f"\n== per-step estimates against {source} (max over the steps both completed, GTSAM's chart)")
    print(f"   {'port / smoother':<58} {'steps':>5} {'max diff':>10}")
    for name, est in estimates.items():
        if name not in saved:
            print(f"   {name:<58}     -          -  (not in {source})")
            continue
        d, n = estimates_difference(saved[name], est)
        print(f"   {name:<58} {n:5d} {_diff(d)}")


def main(argv=None) -> int:
    args = parse_args(argv)
    blas = ("BLAS threads left alone (--native-blas; fejgraph caps its own inside update), OPENBLAS_NUM_THREADS="
            f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}" if args.native_blas else
            f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']} ({limit_blas_threads(1)} OpenBLAS capped at 1 thread)")
    print(f"bench_gtsam_ports: gtsam {gtsam.__version__ if hasattr(gtsam, '__version__') else '4.3'}, "
          f"python {platform.python_version()}, {platform.machine()}; {blas}")
    print(f"update times: process CPU [ms]; steps {args.steps}, lag {args.lag} states, repeat {args.repeat}, "
          f"seed {args.seed}, LM tol {args.lm_tol:g}"
          f"; command: {' '.join(sys.argv)}")
    rows = []
    estimates: dict = {}
    t_all = time.perf_counter()
    for name in args.ports:
        t0 = time.perf_counter()
        port = build_port(name, n_steps=args.steps, lag_steps=args.lag, seed=args.seed)
        build_s = time.perf_counter() - t0
        runs = run_port(port, args)
        rows += report_port(port, runs, build_s)
        estimates.update({f"{name} / {n}": r.estimates for n, r in runs.items() if n.startswith("fejgraph")})
    summary(rows)
    if args.save:
        save_estimates(args.save, estimates)
        print(f"\nestimates of {len(estimates)} fejgraph rows written to {args.save}")
    if args.compare:
        compare_saved(args.compare_data, estimates, args.compare)
    print(f"\ntotal {time.perf_counter() - t_all:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
