"""Incremental FEJ (:mod:`fejgraph.incremental`, iSAM2 as the linear engine) on GTSAM's ported examples.

Each port (:mod:`sims.gtsam_ports`) is replayed, in this one process on identical steps, into
``BFLS`` (``gtsam.BatchFixedLagSmoother``), ``IFLS`` (``gtsam.IncrementalFixedLagSmoother`` with
the example's own ``ISAM2Params``), ``fejgraph FEJ`` (``fejgraph.FixedLagSmoother``, the engine)
and :class:`fejgraph.incremental.IncrementalFEJSmoother` in these settings:

- ``inc FEJ``: the example's ``ISAM2Params`` (relinearize threshold / skip: Pose2/Pose3 0.1 / 1,
  Visual 0.01 / 1, IMU GTSAM's defaults 0.1 / 10), residuals of the factors on first-estimate
  keys re-evaluated at every update (``refresh=0``), one Gauss-Newton step per update;
- ``inc FEJ thr0``: the same with relinearize threshold 0, skip 1 (every other key relinearized
  at every update too);
- ``inc FEJ thr0 x3``: that, with 3 Gauss-Newton steps per update;
- ``inc FEJ thr0 x3 r.05``: residuals refreshed only for keys whose estimate moved more than 0.05;
- ``inc FEJ x3 skip10``: the example's threshold, relinearizeSkip 10, 3 steps (iSAM2's
  relinearization settings apply to the keys without a first estimate only: the first-estimate
  keys are iSAM2's fixed variables, their residuals follow ``refresh``);
- ``iSAM2 thr0 x3``: the ``thr0 x3`` loop with no refresh (``refresh=None``): plain iSAM2, whose
  fixed variables already hold the Jacobians at the first estimates; its distance to
  ``inc FEJ thr0 x3`` is what re-evaluating the residual changes.

Ports where GTSAM's Cholesky stops (``IMUKittiExampleGPS``, ``CombinedImuFactorExample``, and
``ImuFactorISAM2Example_X1deferred`` past step 78 at lag 10: BFLS, IFLS and iSAM2 all "indeterminate
linear system") run every smoother on QR (LM ``MULTIFRONTAL_QR``, iSAM2 ``QR``).

Timing: ``time.process_time`` around each ``update`` (CPU of this process, less disturbed by
other load on the machine than wall time), per step the minimum over ``--repeat`` runs; one BLAS
thread. Printed per row: median update [ms] and its ratio against BFLS, IFLS and fejgraph FEJ;
the max estimate difference (inf-norm of local coordinates, :func:`sims.gtsam_ports.values_difference`)
against BFLS and against fejgraph FEJ up to and including the first marginalizing update, and
against fejgraph FEJ after it (max and median over steps); for the incremental rows, from an
untimed run, the medians over steps of iSAM2's residual gap ``||e_lin - e(x)||`` and of the
residual ``||e(x)||`` (whitened, summed over the window's nonlinear factors;
:meth:`~fejgraph.incremental.IncrementalFEJSmoother.residual_gap`), and the mean number of
variables relinearized (``relin``) and factors refreshed (``refr``) per update.

    python bench/bench_incremental.py                       # Pose2, Pose3, Visual, IMU; 100 steps, lag 10
    python bench/bench_incremental.py --quick               # 25 steps, lag 6, one run
    python bench/bench_incremental.py --ports Pose2ISAM2Example --steps 300 --repeat 3
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"
os.environ.setdefault("MPLBACKEND", "Agg")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import gtsam  # noqa: E402
import numpy as np  # noqa: E402

from fejgraph.blas_threads import limit_blas_threads  # noqa: E402
from fejgraph.fixed_lag import FixedLagSmoother  # noqa: E402
from fejgraph.incremental import IncrementalFEJSmoother  # noqa: E402
from sims.gtsam_ports import build_port, first_marginalization, values_difference  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_gtsam_ports  # noqa: E402
from bench_gtsam_ports import lm_params  # noqa: E402

DEFAULT_PORTS = ("Pose2ISAM2Example", "Pose3ISAM2Example", "VisualISAM2Example", "ImuFactorISAM2Example_X1deferred")
QR_PORTS = {"IMUKittiExampleGPS", "CombinedImuFactorExample", "ImuFactorISAM2Example_X1deferred"}


def isam2(port, qr: bool, threshold=None, skip=None) -> gtsam.ISAM2Params:
    p = port.isam2_params()
    if qr:
        p.setFactorization("QR")
    if threshold is not None:
        p.setRelinearizeThreshold(threshold)
    if skip is not None:
        p.relinearizeSkip = skip
    return p


def run(make, steps, diagnose=False):
    """(per-step CPU ms, estimates, status, residual gaps, relinearized counts) of one replay."""
    times, est, gaps, relin = [], [], [], []
    try:
        s = make()
        for k, st in enumerate(steps):
            t0 = time.process_time()
            s.update(st.factors, st.values, st.stamps)
            times.append((time.process_time() - t0) * 1e3)
            est.append(s.calculateEstimate())
            if diagnose:
                gaps.append(s.residual_gap())
                relin.append((s.relinearized[-1], s.refreshed[-1]))
    except Exception as exc:                   # noqa: BLE001 - reported in the row
        return np.asarray(times), est, f"failed at step {len(times)}: {type(exc).__name__}: {str(exc)[:80]}", gaps, relin
    return np.asarray(times), est, "ok", gaps, relin


def timed(make, steps, repeat):
    times, est, status, _, _ = run(make, steps)
    all_t = [times]
    for _ in range(repeat - 1):
        t, _, st, _, _ = run(make, steps)
        if st == "ok" and len(t) == len(times):
            all_t.append(t)
    return np.min(np.vstack(all_t), axis=0) if len(times) else times, est, status


def smoothers(port, args, qr: bool) -> dict:
    lm = lm_params(args.lm_tol, qr)
    out = {
        "BFLS": lambda: gtsam.BatchFixedLagSmoother(port.lag, lm),
        "IFLS": lambda: gtsam.IncrementalFixedLagSmoother(port.lag, isam2(port, qr)),
        "fejgraph FEJ": lambda: FixedLagSmoother(port.lag, lm),
        "inc FEJ": lambda: IncrementalFEJSmoother(port.lag, isam2(port, qr)),
        "inc FEJ thr0": lambda: IncrementalFEJSmoother(port.lag, isam2(port, qr, 0.0, 1)),
        "inc FEJ thr0 x3": lambda: IncrementalFEJSmoother(port.lag, isam2(port, qr, 0.0, 1), iterations=3),
        "inc FEJ thr0 x3 r.05": lambda: IncrementalFEJSmoother(port.lag, isam2(port, qr, 0.0, 1), refresh=0.05,
                                                               iterations=3),
        "inc FEJ x3 skip10": lambda: IncrementalFEJSmoother(port.lag, isam2(port, qr, None, 10), iterations=3),
        "iSAM2 thr0 x3": lambda: IncrementalFEJSmoother(port.lag, isam2(port, qr, 0.0, 1), refresh=None, iterations=3),
    }
    return out


def diff(a: list, b: list, lo: int, hi: int) -> list:
    return [values_difference(a[k], b[k]) for k in range(lo, min(hi, len(a), len(b)))]


def _f(x, fmt="10.2e"):
    return format(x, fmt) if x is not None and np.isfinite(x) else " " * (int(fmt.split(".")[0]) - 1) + "-"


def report(port, args) -> list[dict]:
    qr = port.name in QR_PORTS
    k_m = first_marginalization(port.steps, port.lag)
    print(f"\n== {port.name}: {len(port.steps)} steps, lag {port.lag_steps} states, first marginalization at "
          f"step {k_m}{', all on QR' if qr else ''}")
    makes = smoothers(port, args, qr)
    res = {n: timed(m, port.steps, args.repeat) for n, m in makes.items()}
    med = {n: float(np.median(r[0])) if len(r[0]) else float("nan") for n, r in res.items()}
    print(f"   {'smoother':<17} {'median ms':>9} {'/BFLS':>6} {'/IFLS':>6} {'/FEJ':>6} {'pre:BFLS':>9} {'pre:FEJ':>9} "
          f"{'post:FEJ max':>12} {'med':>9} {'gap med':>9} {'|e| med':>9} {'relin':>6} {'refr':>6}  status")
    rows = []
    n_pre = (k_m + 1) if k_m is not None else len(port.steps)
    for n, (t, est, status) in res.items():
        pre_b = max(diff(res["BFLS"][1], est, 0, n_pre), default=float("nan")) if n != "BFLS" else float("nan")
        pre_f = max(diff(res["fejgraph FEJ"][1], est, 0, n_pre), default=float("nan")) if n != "fejgraph FEJ" \
            else float("nan")
        post = diff(res["fejgraph FEJ"][1], est, n_pre, len(port.steps)) if n != "fejgraph FEJ" else []
        gap = resid = relin = refr = float("nan")
        if isinstance(makes[n](), IncrementalFEJSmoother):
            _, _, _, gaps, rl = run(makes[n], port.steps, diagnose=True)
            gap = float(np.median([g.gap for g in gaps])) if gaps else float("nan")
            resid = float(np.median([g.residual for g in gaps])) if gaps else float("nan")
            relin = float(np.mean([r[0] for r in rl])) if rl else float("nan")
            refr = float(np.mean([r[1] for r in rl])) if rl else float("nan")
        ratio = {b: med[n] / med[b] if med[b] > 0 else float("nan") for b in ("BFLS", "IFLS", "fejgraph FEJ")}
        print(f"   {n:<17} {_f(med[n], '9.3f')} {_f(ratio['BFLS'], '6.2f')} {_f(ratio['IFLS'], '6.2f')} "
              f"{_f(ratio['fejgraph FEJ'], '6.2f')} {_f(pre_b, '9.1e')} {_f(pre_f, '9.1e')} "
              f"{_f(max(post) if post else None, '12.2e')} {_f(np.median(post) if post else None, '9.1e')} "
              f"{_f(gap, '9.1e')} {_f(resid, '9.1e')} {_f(relin, '6.1f')} {_f(refr, '6.1f')}  {status}")
        rows.append(dict(port=port.name, smoother=n, median=med[n], **{f"ratio_{b}": r for b, r in ratio.items()},
                         pre_bfls=pre_b, pre_fej=pre_f, post_max=max(post) if post else float("nan"),
                         post_median=float(np.median(post)) if post else float("nan"), gap=gap, residual=resid, relin=relin, refreshed=refr,
                         status=status))
    return rows


def parse_args(argv=None) -> argparse.Namespace:
    """``bench_gtsam_ports``'s options (``--ports --steps --lag --repeat --seed --lm-tol --quick``);
    ``--ports`` defaults to the Pose2, Pose3, Visual and IMU ports."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not any(a == "--ports" or a.startswith("--ports=") for a in argv):
        argv += ["--ports", ",".join(DEFAULT_PORTS)]
    return bench_gtsam_ports.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    limit_blas_threads(1)
    print(f"bench_incremental: steps {args.steps}, lag {args.lag}, repeat {args.repeat}, LM tol {args.lm_tol:g}; "
          f"process_time; command: {' '.join(sys.argv)}")
    t0 = time.perf_counter()
    for name in args.ports:
        report(build_port(name, n_steps=args.steps, lag_steps=args.lag, seed=args.seed), args)
    print(f"\ntotal {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
