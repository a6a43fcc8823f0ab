"""Levenberg-Marquardt over the window, the loop of GTSAM's ``BatchFixedLagSmoother::optimize``.

Per iteration: linearize once (:func:`~fejgraph.engine.linearize.linearize_window`), then try
``lambda``: add to every key the damping factor ``|| sqrt(lambda) dx_k ||^2`` (GTSAM's
``lambda I``), solve with GTSAM's multifrontal elimination (``EliminatePreferCholesky``), and
accept the step if the nonlinear error ``0.5 sum ||e(x (+) dx)||^2`` (GTSAM's ``graph.error``:
the robust loss for robust models) decreases; on acceptance ``lambda /= lambdaFactor``, on
rejection ``lambda *= lambdaFactor`` up to ``lambdaUpperBound``. Stop after
``maxIterations`` or when GTSAM's ``checkConvergence`` holds (relative decrease
``<= relativeErrorTol``, absolute decrease ``<= absoluteErrorTol``, or error ``<= errorTol``).
(Stopping the lambda search early at a rejected step below the tolerances, as GTSAM's
``LevenbergMarquardtOptimizer`` does, saves trials but moved CombinedImuFactorExample's estimates
by 3e-3 from BFLS's before any marginalization: the loop stays BFLS's.)
Keys in ``frozen`` (the FIXED variant) get the hard constraint ``dx_k = 0``.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from fejgraph.gtsam_smoothers import gtsam_errors
from fejgraph.validation import check_numbers

__all__ = ["LMSettings", "LMResult", "levenberg_marquardt", "Damping", "GraphSystem", "hessian_diagonal"]



@dataclass(frozen=True)
class LMSettings:
    """GTSAM's ``LevenbergMarquardtParams`` fields the loop uses (defaults: GTSAM's)."""

    max_iterations: int = 100
    relative_error_tol: float = 1e-5
    absolute_error_tol: float = 1e-5
    error_tol: float = 0.0
    lambda_initial: float = 1e-5
    lambda_factor: float = 10.0
    lambda_upper_bound: float = 1e5
    qr: bool = False                  #: linearSolverType QR (MULTIFRONTAL_QR / SEQUENTIAL_QR)
    #: GTSAM's ``diagonalDamping``: damp by ``lambda * max(diag(H), min_diagonal)`` instead of ``lambda I``.
    #: GTSAM's fixed-lag smoothers always use ``lambda I`` whatever their parameters say, so
    #: :meth:`from_gtsam` does not read it (the drop-in keeps their estimates); the studies set it.
    diagonal_damping: bool = False
    min_diagonal: float = 1e-6

    def __post_init__(self):
        check_numbers(self, positive=("max_iterations", "lambda_initial", "lambda_factor", "lambda_upper_bound"),
                      non_negative=("relative_error_tol", "absolute_error_tol", "error_tol", "min_diagonal"))

    @classmethod
    def from_gtsam(cls, p: gtsam.LevenbergMarquardtParams) -> "LMSettings":
        return cls(int(p.getMaxIterations()), float(p.getRelativeErrorTol()), float(p.getAbsoluteErrorTol()),
                   float(p.getErrorTol()), float(p.getlambdaInitial()), float(p.getlambdaFactor()),
                   float(p.getlambdaUpperBound()), "QR" in str(p.getLinearSolverType()))

    def to_gtsam(self) -> gtsam.LevenbergMarquardtParams:
        p = gtsam.LevenbergMarquardtParams()
        p.setMaxIterations(self.max_iterations)
        p.setRelativeErrorTol(self.relative_error_tol)
        p.setAbsoluteErrorTol(self.absolute_error_tol)
        p.setErrorTol(self.error_tol)
        p.setlambdaInitial(self.lambda_initial)
        p.setlambdaFactor(self.lambda_factor)
        p.setlambdaUpperBound(self.lambda_upper_bound)
        if self.qr:
            p.setLinearSolverType("MULTIFRONTAL_QR")
        p.setDiagonalDamping(self.diagonal_damping)
        return p


@dataclass(frozen=True)
class LMResult:
    iterations: int
    trials: int            #: linear solves, accepted or not (GTSAM's intermediateSteps)
    error_before: float
    error_after: float
    values: gtsam.Values


def converged(s: LMSettings, before: float, after: float) -> bool:
    """GTSAM's ``checkConvergence``."""
    if after <= s.error_tol:
        return True
    dec = before - after
    rel = dec / before if before > 0 else 0.0
    return (s.relative_error_tol > 0 and rel <= s.relative_error_tol) or dec <= s.absolute_error_tol


class Damping:
    """Damping factors ``sqrt(lambda) I dx_k = 0`` (frozen keys: ``dx_k = 0`` exactly), cached per key and lambda.

    A key lives for a whole window, lambda takes few values (powers of ``lambdaFactor``), so the
    factors are built once and reused across trials and updates.
    """

    def __init__(self):
        self._cache: dict = {}

    def graph(self, dims: dict, lam: float, frozen, diagonal: dict | None = None) -> gtsam.GaussianFactorGraph:
        """The damping factors; ``diagonal``: per key ``max(diag(H_k), min_diagonal)`` (diagonal damping,
        not cached: it changes with every linearization)."""
        if diagonal is not None:
            return self._diagonal_graph(dims, lam, frozen, diagonal)
        out = gtsam.GaussianFactorGraph()
        cache = self._cache
        for k, d in dims.items():
            tag = (k, d, 0.0 if k in frozen else lam)
            f = cache.get(tag)
            if f is None:
                m = (gtsam.noiseModel.Constrained.All(d) if k in frozen
                     else gtsam.noiseModel.Isotropic.Sigma(d, 1.0 / np.sqrt(lam)))
                f = cache[tag] = gtsam.JacobianFactor(k, np.eye(d), np.zeros(d), m)
            out.push_back(f)
        return out

    def _diagonal_graph(self, dims: dict, lam: float, frozen, diagonal: dict) -> gtsam.GaussianFactorGraph:
        out = gtsam.GaussianFactorGraph()
        unit = {}
        for k, d in dims.items():
            if k in frozen:
                out.push_back(self.graph({k: d}, lam, frozen).at(0))
                continue
            m = unit.get(d)
            if m is None:
                m = unit[d] = gtsam.noiseModel.Unit.Create(d)
            out.push_back(gtsam.JacobianFactor(k, np.diag(np.sqrt(lam * diagonal[k])), np.zeros(d), m))
        return out

    def forget(self, keys) -> None:
        """Drop the cached factors of ``keys`` (marginalized keys)."""
        ks = set(keys)
        for tag in [t for t in self._cache if t[0] in ks]:
            del self._cache[tag]



class GraphSystem:
    """The window's linear system as a ``GaussianFactorGraph``, solved by GTSAM's multifrontal elimination."""

    def __init__(self, lin: gtsam.GaussianFactorGraph, dims: dict, frozen, damping: "Damping", ordering=None,
                 qr: bool = False, min_diagonal: float | None = None):
        self.lin, self.dims, self.frozen, self.damping, self.qr = lin, dims, frozen, damping, qr
        self.ordering = ordering if ordering is not None else gtsam.Ordering.ColamdGaussianFactorGraph(lin)
        self.diagonal = None if min_diagonal is None else hessian_diagonal(lin, dims, min_diagonal)

    def solve(self, lam: float) -> gtsam.VectorValues:
        damped = gtsam.GaussianFactorGraph()
        damped.push_back(self.lin)
        damped.push_back(self.damping.graph(self.dims, lam, self.frozen, self.diagonal))
        with gtsam_errors():
            if self.qr:
                return damped.optimize(self.ordering, gtsam.EliminateQR)
            return damped.optimize(self.ordering)


def hessian_diagonal(lin: gtsam.GaussianFactorGraph, dims: dict, floor: float) -> dict:
    """``{key: max(diag(H_k), floor)}`` of a linear graph (``H = sum_f`` information of each factor)."""
    acc = {k: np.zeros(d) for k, d in dims.items()}
    for i in range(lin.size()):
        f = lin.at(i)
        if f is None:
            continue
        info = np.diag(gtsam.HessianFactor(f).information())
        o = 0
        for k in f.keys():
            d = dims[k]
            acc[k] += info[o:o + d]
            o += d
    return {k: np.maximum(v, floor) for k, v in acc.items()}


def levenberg_marquardt(system_at, error, values: gtsam.Values, s: LMSettings, has_work: bool = True,
                        err0: float | None = None, retract=None) -> LMResult:
    """Minimize ``error`` from ``values``; ``system_at(values)`` gives a system with ``solve(lambda) -> dx``;
    ``err0``: ``error(values)`` if already evaluated; ``retract(values, dx)``: the step's retraction
    (default GTSAM's ``values.retract(dx)``)."""
    err0 = err = float(error(values)) if err0 is None else float(err0)
    it = trials = 0
    if err0 <= s.error_tol or not has_work:
        return LMResult(0, 0, err0, err0, values)
    lam = s.lambda_initial
    while True:
        before = err
        system = system_at(values)
        while True:
            delta = system.solve(lam)
            trials += 1
            cand = values.retract(delta) if retract is None else retract(values, delta)
            e = float(error(cand))
            if e < err:
                values, err = cand, e
                lam /= s.lambda_factor
                break
            if lam >= s.lambda_upper_bound:
                break
            lam *= s.lambda_factor
        it += 1
        if it >= s.max_iterations or converged(s, before, err):
            break
    return LMResult(it, trials, err0, err, values)
