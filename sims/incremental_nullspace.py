"""Information along the unobservable directions: incremental FEJ (iSAM2) against the engine's FEJ and STANDARD.

A window's information matrix ``Lambda`` (the linear system the smoother solves, marginal factors
included) should hold no information along the directions no measurement sees (global translation
and rotation for a pose graph; plus scale for monocular vision), evaluated where its Jacobians
were taken. The measure is :mod:`fejgraph.observability`'s ``rho = [tr((N^T N)^-1 N^T Lambda N) / k] /
[tr(Lambda) / n]`` over all directions (0: none; order 1: as well determined as an average
direction), with ``N`` from :func:`fejgraph.nullspace.analytic_nullspace`:

- iSAM2 smoothers (:class:`fejgraph.incremental.IncrementalFEJSmoother`, ``gtsam.IncrementalFixedLagSmoother``):
  ``Lambda`` from iSAM2's factors linearized at its linearization point ``theta`` (its cache; marginal
  factors are constant in iSAM2's ``delta``), ``N`` at ``theta``;
- the engine (``fejgraph.FixedLagSmoother``, FEJ / STANDARD): :func:`fejgraph.observability.spurious_information`.

The problems are GTSAM's ported examples with their absolute priors made weak (``--gauge-sigma``,
default 100: information 1e-4 against the measurements' 25-1300), so the gauge fixes the
directions only weakly; that weak prior sets the floor ``rho`` of a consistent estimator
(``BATCH``, which never marginalizes, is printed as that floor)::

    python -m sims.incremental_nullspace                       # Pose3ISAM2Example, lag 6, 30 steps
    python -m sims.incremental_nullspace --port VisualISAM2Example
"""
from __future__ import annotations

import argparse
import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import gtsam  # noqa: E402
import numpy as np  # noqa: E402

from custom_factors.values import value_type  # noqa: E402
from fejgraph.fixed_lag import FixedLagSmoother  # noqa: E402
from fejgraph.incremental import IncrementalFEJSmoother  # noqa: E402
from fejgraph.nullspace import POINT, POSE, analytic_nullspace  # noqa: E402
from fejgraph.observability import key_kind, spurious_information  # noqa: E402
from fejgraph.variants import Variant  # noqa: E402
from sims.gtsam_ports import build_port  # noqa: E402

__all__ = ["weak_gauge", "isam2_rho", "nullspace_check", "DIRECTIONS"]

#: unobservable directions per port
DIRECTIONS = {"Pose3ISAM2Example": ("translation", "rotation"),
              "VisualISAM2Example": ("translation", "rotation", "scale")}


def weak_gauge(steps: list, sigma: float) -> list:
    """``steps`` with every ``PriorFactorPose3`` / ``PriorFactorPoint3`` given isotropic ``sigma``."""
    out = []
    for st in steps:
        g = gtsam.NonlinearFactorGraph()
        for i in range(st.factors.size()):
            f = st.factors.at(i)
            if isinstance(f, gtsam.PriorFactorPose3):
                f = gtsam.PriorFactorPose3(f.keys()[0], f.prior(), gtsam.noiseModel.Isotropic.Sigma(6, sigma))
            elif isinstance(f, gtsam.PriorFactorPoint3):
                f = gtsam.PriorFactorPoint3(f.keys()[0], f.prior(), gtsam.noiseModel.Isotropic.Sigma(3, sigma))
            g.push_back(f)
        out.append(type(st)(g, st.values, st.stamps))
    return out


def _rho(Lam: np.ndarray, N: np.ndarray) -> float:
    G, M = N.T @ N, N.T @ Lam @ N
    return float(np.trace(np.linalg.solve(G, M)) / N.shape[1] / (np.trace(Lam) / Lam.shape[0]))


def isam2_rho(isam: gtsam.ISAM2, directions) -> float:
    """``rho`` of iSAM2's linear system at its linearization point (module docstring)."""
    theta, graph = isam.getLinearizationPoint(), isam.getFactorsUnsafe()
    lin = gtsam.GaussianFactorGraph()
    for i in range(graph.size()):
        f = graph.at(i)
        if f is not None:
            lin.push_back(f.linearize(theta))
    keys = sorted(int(k) for k in theta.keys())
    dims = {k: int(d) for k, d in theta.dims().items()}
    kinds, points = {}, {}
    for k in keys:
        kinds[k] = key_kind(k, value_type(theta, k, dims[k]), dims[k])
        points[k] = theta.atPose3(k).matrix() if kinds[k] == POSE else np.asarray(theta.atPoint3(k), float)
        if kinds[k] not in (POSE, POINT):
            raise ValueError(f"key {k}: kind {kinds[k]} has no analytic nullspace here")
    order = gtsam.Ordering()
    for k in keys:
        order.push_back(k)
    Lam = lin.augmentedHessian(order)[:-1, :-1]
    N = np.hstack(list(analytic_nullspace(points, kinds, dims, keys, "gtsam", directions).values()))
    return _rho(Lam, N)


def nullspace_check(port_name: str = "Pose3ISAM2Example", n_steps: int = 30, lag_steps: int = 6,
                    gauge_sigma: float = 100.0) -> dict:
    """``rho`` after each update, per smoother (module docstring): name -> array over steps."""
    port = build_port(port_name, n_steps=n_steps, lag_steps=lag_steps)
    steps = weak_gauge(port.steps, gauge_sigma)
    directions = DIRECTIONS[port_name]
    lm = gtsam.LevenbergMarquardtParams()
    p, q = port.isam2_params(), port.isam2_params()
    p.setRelinearizeThreshold(0.0)
    p.relinearizeSkip = 1
    for params in (p, q):              # the weak gauge makes Cholesky stop: QR
        params.setFactorization("QR")
    runs = {
        "BATCH (floor)": ("engine", FixedLagSmoother(port.lag, lm, variant=Variant.BATCH)),
        "engine FEJ": ("engine", FixedLagSmoother(port.lag, lm)),
        "engine STANDARD": ("engine", FixedLagSmoother(port.lag, lm, variant=Variant.STANDARD)),
        "inc FEJ thr0 x3": ("isam2", IncrementalFEJSmoother(port.lag, p, iterations=3)),
        "IFLS": ("isam2", gtsam.IncrementalFixedLagSmoother(port.lag, q)),
    }
    out = {name: [] for name in runs}
    for st in steps:
        for name, (kind, s) in runs.items():
            s.update(st.factors, st.values, st.stamps)
            if kind == "engine":
                out[name].append(spurious_information(s.core, directions)["window"].total)
            else:
                out[name].append(isam2_rho(s.getISAM2(), directions))
    return {name: np.asarray(v) for name, v in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--port", default="Pose3ISAM2Example", choices=sorted(DIRECTIONS))
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--lag", type=int, default=6)
    ap.add_argument("--gauge-sigma", type=float, default=100.0)
    args = ap.parse_args(argv)
    if args.steps < 1 or args.lag < 1 or not args.gauge_sigma > 0:
        ap.error("--steps and --lag must be >= 1, --gauge-sigma > 0")
    res = nullspace_check(args.port, args.steps, args.lag, args.gauge_sigma)
    print(f"rho along {', '.join(DIRECTIONS[args.port])} ({args.port}, lag {args.lag}, {args.steps} steps, gauge "
          f"sigma {args.gauge_sigma:g}); command: python -m sims.incremental_nullspace {' '.join(sys.argv[1:])}")
    print(f"   {'smoother':<18} {'median':>9} {'max':>9} {'last':>9}")
    for name, r in res.items():
        print(f"   {name:<18} {np.median(r):9.2e} {r.max():9.2e} {r[-1]:9.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
