"""Helpers for GTSAM's own smoothers run as they are (the LOCK and BATCH references).

No I/O. Four concerns:

- parameters: :func:`make_lm_params` (``BatchFixedLagSmoother``),
  :func:`make_isam2_params` (``IncrementalFixedLagSmoother``, full-history iSAM2);
- one frame's update, timed: :func:`fixed_lag_update` (a fixed-lag smoother, then empty updates),
  :func:`isam2_update` (full-history iSAM2, empty updates until its step is small);
- covariance: :func:`marginal_covariance` (iSAM2's and ``IncrementalFixedLagSmoother``'s, symmetrized);
  ``BatchFixedLagSmoother``, which from Python has no ``marginalCovariance``:
  :func:`batch_fixed_lag_covariance`;
- errors: :func:`translate_gtsam_error` / :func:`gtsam_errors` turn GTSAM's
  ``RuntimeError`` strings into fejgraph's typed errors, naming the key.
"""
from __future__ import annotations

import re
import time
from contextlib import contextmanager

import gtsam
import numpy as np

from fejgraph.errors import FejgraphError, UnderconstrainedError, UnknownKeyError, key_name


def make_lm_params(max_iterations: int = 100, relative_error_tol: float = 1e-5,
                   absolute_error_tol: float = 1e-5, lambda_initial: float = 1e-5) -> gtsam.LevenbergMarquardtParams:
    """Levenberg-Marquardt parameters; the defaults are GTSAM's own (``LevenbergMarquardtParams()``)."""
    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(max_iterations)
    p.setRelativeErrorTol(relative_error_tol)
    p.setAbsoluteErrorTol(absolute_error_tol)
    p.setlambdaInitial(lambda_initial)
    return p


def make_isam2_params(relinearize_threshold: float = 0.01, relinearize_skip: int = 1,
                      dogleg: bool = True) -> gtsam.ISAM2Params:
    """iSAM2 parameters.

    - ``relinearize_threshold``: a variable is relinearized when ``max |delta| >=`` this
      (rad / m); 0 relinearizes every variable at every update (full batch Gauss-Newton).
    - ``relinearize_skip``: check for relinearization every this many updates (1: every update).
    - ``dogleg``: Powell's dogleg trust region instead of plain Gauss-Newton steps; it
      damps the low-disparity / far-landmark steps that otherwise blow up (DESIGN.md).
    """
    p = gtsam.ISAM2Params()
    p.setRelinearizeThreshold(float(relinearize_threshold))
    p.relinearizeSkip = int(relinearize_skip)
    if dogleg:
        p.setOptimizationParams(gtsam.ISAM2DoglegParams())
    else:
        p.setOptimizationParams(gtsam.ISAM2GaussNewtonParams())
    return p


def fixed_lag_update(smoother, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                     stamps: gtsam.FixedLagSmootherKeyTimestampMap, extra_updates: int = 0) -> float:
    """``smoother.update(graph, values, stamps)``, then ``extra_updates`` empty ``update()`` calls (they add
    nothing and marginalize nothing: no stamp is newer); the wall time in ms. GTSAM errors typed."""
    with gtsam_errors():
        t0 = time.perf_counter()
        smoother.update(graph, values, stamps)
        for _ in range(extra_updates):
            smoother.update()
        return (time.perf_counter() - t0) * 1e3


def isam2_update(isam: gtsam.ISAM2, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                 max_updates: int, delta_tol: float) -> tuple[float, int]:
    """``isam.update(graph, values)``, then empty ``update()`` calls while ``max |delta| > delta_tol``,
    ``max_updates`` in all at most; (wall time in ms, updates run). GTSAM errors typed."""
    with gtsam_errors():
        t0 = time.perf_counter()
        isam.update(graph, values)
        n = 1
        while n < max_updates and np.abs(isam.getDelta().vector()).max() > delta_tol:
            isam.update()
            n += 1
        return (time.perf_counter() - t0) * 1e3, n


def marginal_covariance(smoother, key: int) -> np.ndarray:
    """``smoother.marginalCovariance(key)`` (``ISAM2``, ``IncrementalFixedLagSmoother``: the Bayes tree at its
    linearization point) symmetrized, ``(C + C^T) / 2``. GTSAM errors typed, naming ``key``."""
    with gtsam_errors(key):
        cov = np.asarray(smoother.marginalCovariance(key))
    return 0.5 * (cov + cov.T)


def smoother_graph(smoother) -> gtsam.NonlinearFactorGraph:
    """The smoother's active factors as a graph; ``getFactors()`` holds empty slots (``None``), skipped."""
    graph = gtsam.NonlinearFactorGraph()
    factors = smoother.getFactors()
    for i in range(factors.size()):
        f = factors.at(i)
        if f is not None:
            graph.add(f)
    return graph


def batch_fixed_lag_covariance(smoother: gtsam.BatchFixedLagSmoother, key: int) -> np.ndarray:
    """Marginal covariance of ``key`` in a ``BatchFixedLagSmoother``, in the chart at its linearization point.

    ``gtsam.Marginals`` on the smoother's factors (marginal priors included) at
    ``getLinearizationPoint()``, not at ``calculateEstimate()``. The two differ
    only for keys touched by a marginal factor: with ``enforceConsistency`` (the
    default, not settable from Python) such a key's linearization point stays at
    its value when the marginal was formed (the lock point) and its estimate is
    the lock point retracted by ``getDelta()``. The marginal factors are
    ``LinearContainerFactor``s linearized at that lock point, so linearizing the
    other factors at the same point gives the information matrix the smoother
    actually solves with; linearizing them at the estimate would mix two points.
    For keys in no marginal factor (e.g. the newest pose) both points coincide: the
    smoother keeps a nonzero delta only on marginal-factor keys (checked on the VO room).
    Cost: one elimination of the whole window per call (Cholesky: the Python
    ``Marginals`` offers no factorization choice).
    """
    graph = smoother_graph(smoother)
    values = smoother.getLinearizationPoint()
    with gtsam_errors(key):
        marginals = gtsam.Marginals(graph, values)
        cov = np.asarray(marginals.marginalCovariance(key))
    return 0.5 * (cov + cov.T)


_VARIABLE_RE = re.compile(r"variable\s+(\d+)")
_MISSING_KEY_RE = re.compile(r'''(?:key\s+"([^"]+)"|variable\s+'([^']+)')''')
_SYMBOL_RE = re.compile(r"^([A-Za-z])(\d+)$")


def _parse_key(text: str) -> int | None:
    """Key from a GTSAM key string: ``l7`` (a Symbol) or an integer."""
    m = _SYMBOL_RE.match(text)
    if m:
        return int(gtsam.Symbol(m.group(1), int(m.group(2))).key())
    if text.isdigit():
        return int(text)
    return None


def translate_gtsam_error(exc: BaseException, key: int | None = None) -> Exception | None:
    """A typed fejgraph error for a GTSAM exception, or None if it is not one we know.

    ``key``: the key queried, named when GTSAM's message names none.

    - "Indeterminate (Indeterminant) linear system ... near variable <key>" ->
      :class:`UnderconstrainedError` with ``keys=(key,)``;
    - 'Attempting to at the key "l7", which does not exist in the Values' (``RuntimeError``),
      "Requested variable 'l7' is not in this VectorValues" (``IndexError``), or
      "Requested the BayesTree clique for a key that is not in the BayesTree" (``IndexError``,
      iSAM2, no key named) -> :class:`UnknownKeyError` (never added, or already marginalized).
    """
    msg = str(exc)
    if "ndetermina" in msg:  # 4.3 spells it "Indeterminate", older releases "Indeterminant"
        m = _VARIABLE_RE.search(msg)
        keys = (int(m.group(1)),) if m else ()
        near = key_name(keys[0]) if keys else "an unnamed variable"
        return UnderconstrainedError(f"GTSAM: indeterminate linear system near variable {near}: the variable is "
                                     "under-constrained or the system too poorly conditioned", keys)
    if "does not exist" in msg or "is not in this VectorValues" in msg or "not in the BayesTree" in msg:
        m = _MISSING_KEY_RE.search(msg)
        text = (m.group(1) or m.group(2)) if m else None
        if text:
            key = _parse_key(text)
        name = key_name(key) if key is not None else (text or "?")
        return UnknownKeyError(f"GTSAM: key {name} does not exist in the smoother's values "
                               "(never added, or already marginalized)")
    return None


@contextmanager
def gtsam_errors(key: int | None = None):
    """Re-raise GTSAM's ``RuntimeError``/``IndexError`` as typed fejgraph errors (chained); unknown ones and
    fejgraph's own pass unchanged. ``key``: the key being queried, if any (see :func:`translate_gtsam_error`)."""
    try:
        yield
    except FejgraphError:
        raise           # already typed (a nested gtsam_errors): kept as it is
    except (RuntimeError, IndexError) as exc:
        typed = translate_gtsam_error(exc, key)
        if typed is None:
            raise
        raise typed from exc
