"""Where the engine's FEJ Levenberg-Marquardt stops, against FEJ's Gauss-Newton fixed point (iSAM2).

FEJ's step solves ``A(x_bar)^T (A(x_bar) dx + e(x)) = 0``; its fixed point has the *FEJ gradient*
``g = A(x_bar)^T e(x) = 0`` (marginal priors included). That point is not the minimum of the
nonlinear error ``0.5 ||e(x)||^2`` (whose gradient is ``A(x)^T e(x)``), so an LM loop that accepts a
step only when the nonlinear error decreases (the engine's, GTSAM's) can stop before it. Per update
of a port this prints, for ``fejgraph.FixedLagSmoother`` (FEJ) and for
:class:`fejgraph.incremental.IncrementalFEJSmoother` (relinearize threshold 0, residual refresh,
``--iterations`` Gauss-Newton steps): the inf-norm of each one's FEJ gradient at its own estimate,
how far the engine stopped from the fixed point in the window's own information
(``sqrt(2 * decrement)`` standard deviations, :func:`newton_decrement`), and the distance
between the two estimates::

    python bench/incremental_fixed_point.py --port Pose3ISAM2Example --steps 14 --lag 6
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402

import gtsam  # noqa: E402
import numpy as np  # noqa: E402

from fejgraph.fixed_lag import FixedLagSmoother  # noqa: E402
from fejgraph.incremental import IncrementalFEJSmoother  # noqa: E402
from sims.gtsam_ports import PORTS, build_port, values_difference  # noqa: E402


def isam2_fej_gradient(s: IncrementalFEJSmoother) -> float:
    """inf-norm of ``sum_f A_f^T (A_f delta - b_f)``: the gradient of iSAM2's linear model at its estimate."""
    isam = s.getISAM2()
    theta, delta, graph = isam.getLinearizationPoint(), isam.getDelta(), isam.getFactorsUnsafe()
    g = {}
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        lin = gtsam.JacobianFactor(f.linearize(theta)) if not isinstance(f, gtsam.LinearContainerFactor) \
            else f.linearize(theta)
        info = gtsam.HessianFactor(lin) if not isinstance(lin, gtsam.HessianFactor) else lin
        keys = [int(k) for k in info.keys()]
        dx = np.concatenate([delta.at(k) for k in keys])
        grad = np.asarray(info.information(), float) @ dx - np.asarray(info.linearTerm(), float).ravel()
        o = 0
        for k in keys:
            d = len(delta.at(k))
            g[k] = g.get(k, 0.0) + grad[o:o + d]
            o += d
    return max(float(np.abs(v).max()) for v in g.values())


def newton_decrement(lin: gtsam.GaussianFactorGraph) -> float:
    """``g^T H^-1 g / 2`` of a linear system: the decrease a full Gauss-Newton step would still make,
    i.e. half the squared Mahalanobis distance (in the window's information) to the FEJ fixed point."""
    H, eta = lin.hessian()
    return 0.5 * float(eta @ np.linalg.solve(H, eta))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--port", default="Pose3ISAM2Example", choices=sorted(PORTS))
    ap.add_argument("--steps", type=int, default=14)
    ap.add_argument("--lag", type=int, default=6)
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--lm-tol", type=float, default=1e-12)
    args = ap.parse_args(argv)
    if args.steps < 1 or args.lag < 1 or args.iterations < 1 or not args.lm_tol > 0:
        ap.error("--steps, --lag, --iterations must be >= 1 and --lm-tol > 0")
    port = build_port(args.port, n_steps=args.steps, lag_steps=args.lag)
    lm = gtsam.LevenbergMarquardtParams()
    lm.setRelativeErrorTol(args.lm_tol)
    lm.setAbsoluteErrorTol(args.lm_tol)
    eng = FixedLagSmoother(port.lag, lm)
    p = port.isam2_params()
    p.setRelinearizeThreshold(0.0)
    p.relinearizeSkip = 1
    inc = IncrementalFEJSmoother(port.lag, p, iterations=args.iterations)
    print(f"{args.port}, lag {args.lag}, LM tol {args.lm_tol:g}, iSAM2 {args.iterations} Gauss-Newton steps per update; "
          f"command: python bench/incremental_fixed_point.py {' '.join(sys.argv[1:])}")
    print(f"   {'step':>4} {'engine |g|':>11} {'to fixed [sd]':>14} {'LM iter':>7} {'iSAM2 |g|':>11} {'est diff':>9}")
    for k, st in enumerate(port.steps):
        res = eng.update(st.factors, st.values, st.stamps)
        inc.update(st.factors, st.values, st.stamps)
        lin = eng.core.linearize()
        g_eng = float(np.abs(lin.gradientAtZero().vector()).max())
        print(f"   {k:>4} {g_eng:11.2e} {np.sqrt(2.0 * max(newton_decrement(lin), 0.0)):14.1e} "
              f"{res.iterations:7d} {isam2_fej_gradient(inc):11.2e} "
              f"{values_difference(eng.calculateEstimate(), inc.calculateEstimate()):9.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
