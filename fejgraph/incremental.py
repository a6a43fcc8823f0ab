"""Incremental FEJ fixed-lag smoothing: GTSAM's ``IncrementalFixedLagSmoother`` (iSAM2) as the linear engine.

FEJ (Huang et al.; Dong-Si & Mourikis eq. 19-22): a factor's Jacobian is evaluated at the *mixed
point* ``x_bar`` (each key's first estimate if it has one, else its estimate), its residual at the
estimate ``x``: the linear factor is ``|| A(x_bar) dx + e(x) ||^2``.

iSAM2 already keeps half of it. When ``marginalizeLeaves`` (GTSAM's ``IncrementalFixedLagSmoother``)
puts a marginal factor on keys ``x_R``, iSAM2 adds them to its *fixed variables*
(``ISAM2.getFixedVariables``): their linearization point ``theta_R`` never moves again. So every
factor on them is linearized with ``x_R`` at ``theta_R``, the value of ``x_R`` when it first
touched a marginal factor: its first estimate, recorded by the engine's rule (at each
marginalization of ``x_M`` the keys it shares factors with), for every key type (biases and
calibrations too, which the engine relinearizes). Those Jacobians are FEJ's.

The other half iSAM2 drops: it keeps a factor's linearization ``(A, e(theta))`` and uses the linear
extrapolation ``e(theta) + A (x (-) theta)`` as its residual. For a fixed key ``theta`` never moves,
so the residual of every factor on a first-estimate key is never evaluated again, however far the
estimate goes. :class:`IncrementalFEJSmoother` puts it back: at the start of each update (and of each
extra Gauss-Newton step) every factor on a fixed key whose estimate has moved more than
``refresh`` (inf-norm of ``x_k (-) theta_k``, as iSAM2's ``relinearizeThreshold``) is removed from
iSAM2 and added again wrapped (:func:`refreshed_factor`): Jacobian ``A(x_bar)`` (``x_bar = theta``:
the first estimates on the fixed keys), residual ``e(x_c) - A (x_c (-) theta)`` with ``x_c`` the
estimate then (the fixed keys' estimates written over ``theta``). Its linear model
``A dx + e(x_c) - A (x_c (-) theta)`` equals ``e(x_c)`` at ``x_c``: FEJ's linear factor at ``x_c``.

What holds and what does not, against :class:`fejgraph.FixedLagSmoother` (``Variant.FEJ``):

- Jacobians at the first estimates: exact (iSAM2's fixed variables), also for biases and
  calibrations, which the engine gives no first estimate;
- residual at the current estimate: at the start of each step for the refreshed factors
  (``refresh=0``: all of them, every step); after iSAM2's step the residual is the linear
  extrapolation again until the next refresh. ``refresh=None``: never (plain iSAM2 semantics);
- the non-fixed keys follow iSAM2's own relinearization (``relinearizeThreshold``,
  ``relinearizeSkip``), and a refreshed factor re-linearized by iSAM2 later keeps its ``x_c``;
- iterations: one Gauss-Newton step per update (``iterations=n``: ``n``), no LM damping;
- a refresh removes and re-adds factors: their slots change (``getFactors``), and iSAM2
  re-eliminates the cliques on their keys.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

__all__ = ["refreshed_factor", "IncrementalFEJSmoother", "ResidualGap"]


def _augmented(f: gtsam.NonlinearFactor, values: gtsam.Values) -> np.ndarray:
    """``[A | b]`` of ``f`` linearized at ``values``, whitened (GTSAM: ``b = -e_w``)."""
    return f.linearize(values).augmentedJacobian()


def refreshed_factor(f: gtsam.NoiseModelFactor, current: gtsam.Values, dims: dict) -> gtsam.CustomFactor:
    """``f`` as a ``CustomFactor`` whose linearization at ``theta`` is ``(A_w(theta), e_c - A_w(theta) d)``.

    ``current``: the estimates ``x_c`` of some of ``f``'s keys (copied now); ``e_c = e_w(x_c)``,
    the whitened residual of ``f`` at ``theta`` with ``current`` written over it; ``d`` stacks
    ``theta_k.localCoordinates(x_c,k)`` over the keys (zero for keys not in ``current``). Robust
    models: GTSAM's reweighting at the point of each linearization (``A`` at ``theta``, ``e_c`` at
    ``x_c``). The wrapper's noise model is the unit one (the whitening is ``f``'s).
    """
    keys = [int(k) for k in f.keys()]
    ends = np.cumsum([dims[k] for k in keys]).tolist()
    blocks = list(enumerate(zip([0] + ends[:-1], ends)))
    cur_keys = [k for k in keys if current.exists(k)]
    cur = current.extract(cur_keys)
    cur_blocks = [blocks[keys.index(k)][1] + (k,) for k in cur_keys]

    def error(this, theta, H):
        lin = _augmented(f, theta)
        A = lin[:, :-1]
        if cur_keys:
            xc = theta.extract(keys)
            d = theta.extract(cur_keys).localCoordinates(cur)
            xc.update(cur)
            r = -_augmented(f, xc)[:, -1]
            for a, b, k in cur_blocks:
                r = r - A[:, a:b] @ d.at(k)
        else:
            r = -lin[:, -1]
        if H is not None:
            for i, (a, b) in blocks:
                H[i] = A[:, a:b]
        return r

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(int(f.dim())), keys, error)


@dataclass(frozen=True)
class ResidualGap:
    """iSAM2's linearized residual against the residual at the estimate, over the window's nonlinear factors.

    ``gap = ||(e_w(theta) + A (x (-) theta)) - e_w(x)||`` (2-norm over all factors' rows),
    ``residual = ||e_w(x)||``; ``gradient_gap = ||A^T gap||`` (what it changes in the Gauss-Newton
    right-hand side), ``gradient = ||A^T e_w(x)||`` (both over the nonlinear factors only).
    """

    gap: float
    residual: float
    gradient_gap: float
    gradient: float
    factors: int

    @property
    def relative(self) -> float:
        return self.gap / self.residual if self.residual > 0 else 0.0


class IncrementalFEJSmoother:
    """GTSAM's fixed-lag API (``update``, ``calculateEstimate``, ...) on iSAM2 with FEJ residual refreshes.

    ``IncrementalFEJSmoother(lag, params=None, refresh=0.0, iterations=1)``: ``params`` a
    ``gtsam.ISAM2Params`` (default: GTSAM's); ``refresh`` the move of a first-estimate key's
    estimate from its first estimate (inf-norm in its chart) beyond which the residuals of its
    factors are re-evaluated (``0``: every step; ``None``: never, plain iSAM2); ``iterations``
    Gauss-Newton steps per update (module docstring).
    """

    def __init__(self, smootherLag: float, params: gtsam.ISAM2Params | None = None, refresh: float | None = 0.0,
                 iterations: int = 1):
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
            raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
        if refresh is not None and not (isinstance(refresh, (int, float)) and refresh >= 0):
            raise ValueError(f"refresh must be a number >= 0 or None, got {refresh!r}")
        lag = float(smootherLag)
        if math.isnan(lag) or lag < 0:
            raise ValueError(f"smootherLag must be >= 0, got {smootherLag!r}")
        self.lag, self.refresh, self.iterations = lag, refresh, iterations
        self.ifls = (gtsam.IncrementalFixedLagSmoother(lag, params) if params is not None
                     else gtsam.IncrementalFixedLagSmoother(lag))
        self.dims: dict[int, int] = {}
        self._orig: dict[int, gtsam.NonlinearFactor] = {}   # slot of a refreshed factor -> the caller's factor
        self.refreshed: list[int] = []                      #: factors refreshed per update (all steps)
        self.relinearized: list[int] = []                   #: variables iSAM2 relinearized per update

    # ------------------------------------------------------------------ update
    def update(self, newFactors=None, newTheta=None, timestamps=None, factorsToRemove=()):
        newFactors = newFactors if newFactors is not None else gtsam.NonlinearFactorGraph()
        newTheta = newTheta if newTheta is not None else gtsam.Values()
        stamps = {int(k): float(t) for k, t in (timestamps or {}).items()}
        self.dims.update({int(k): int(d) for k, d in newTheta.dims().items()})
        isam = self.ifls.getISAM2()
        remove = [int(i) for i in factorsToRemove]
        for i in remove:
            self._orig.pop(i, None)
        n_ref = n_rel = 0
        for step in range(self.iterations):
            last = step == self.iterations - 1
            graph, drop, wrapped = self._refresh(isam, set(remove))
            n_ref += len(wrapped)
            if step == 0:
                graph.push_back(newFactors)
                drop += remove
                theta, when = newTheta, stamps
                if not last:          # no marginalization before the last step: new stamps held back
                    prev = max(self.ifls.timestamps().values(), default=None)
                    when = {k: (t if prev is None else min(t, prev)) for k, t in stamps.items()}
                res = self.ifls.update(graph, theta, when, drop)
                result = self.ifls.getISAM2Result()
            elif not last:
                result = isam.update(graph, gtsam.Values(), drop)
            else:
                res = self.ifls.update(graph, gtsam.Values(), stamps, drop)
                result = self.ifls.getISAM2Result()
            n_rel += result.getVariablesRelinearized()
            slots = list(result.getNewFactorsIndices())
            for slot, f in zip(slots, wrapped):
                self._orig[int(slot)] = f
        self.refreshed.append(n_ref)
        self.relinearized.append(n_rel)
        present = self.ifls.getLinearizationPoint()
        for k in [k for k in self.dims if not present.exists(k)]:
            del self.dims[k]
        graph = isam.getFactorsUnsafe()
        for i in [i for i in self._orig if i >= graph.size() or graph.at(i) is None]:
            del self._orig[i]
        return res

    def _refresh(self, isam: gtsam.ISAM2, skip: set) -> tuple[gtsam.NonlinearFactorGraph, list[int], list]:
        """(wrappers, slots they replace, the caller's factors they wrap) for the factors to refresh now."""
        out = gtsam.NonlinearFactorGraph()
        if self.refresh is None:
            return out, [], []
        fixed = [int(k) for k in isam.getFixedVariables()]
        if not fixed:
            return out, [], []
        theta, est = isam.getLinearizationPoint(), isam.calculateEstimate()
        fixed = [k for k in fixed if theta.exists(k)]
        move = theta.extract(fixed).localCoordinates(est.extract(fixed))
        moved = [k for k in fixed if np.max(np.abs(move.at(k)), initial=0.0) > self.refresh]
        if not moved:
            return out, [], []
        graph, index = isam.getFactorsUnsafe(), isam.getVariableIndex()
        slots = sorted({int(i) for k in moved for i in index.at(k)} - skip)
        fixed_set = set(fixed)
        drop, wrapped = [], []
        for i in slots:
            f = self._orig.get(i, graph.at(i))
            if not isinstance(f, gtsam.NoiseModelFactor):       # marginal factors, smart factors
                continue
            keys = [int(k) for k in f.keys()]
            out.push_back(refreshed_factor(f, est.extract([k for k in keys if k in fixed_set]), self.dims))
            drop.append(i)
            wrapped.append(f)
            self._orig.pop(i, None)
        return out, drop, wrapped

    # ------------------------------------------------------------------ queries (GTSAM's names)
    def calculateEstimate(self) -> gtsam.Values:
        return self.ifls.calculateEstimate()

    def getLinearizationPoint(self) -> gtsam.Values:
        return self.ifls.getLinearizationPoint()

    def first_estimates(self) -> gtsam.Values:
        """The first estimates: iSAM2's linearization point of its fixed variables (module docstring)."""
        isam = self.ifls.getISAM2()
        theta = isam.getLinearizationPoint()
        return theta.extract([int(k) for k in isam.getFixedVariables() if theta.exists(int(k))])

    def getFactors(self) -> gtsam.NonlinearFactorGraph:
        return self.ifls.getFactors()

    def getISAM2(self) -> gtsam.ISAM2:
        return self.ifls.getISAM2()

    def marginalCovariance(self, key: int) -> np.ndarray:
        return np.asarray(self.ifls.marginalCovariance(int(key)))

    def timestamps(self) -> dict:
        return dict(self.ifls.timestamps())

    # ------------------------------------------------------------------ diagnostics
    def linear_system(self) -> gtsam.GaussianFactorGraph:
        """The window's linear factors as iSAM2 holds them: every factor linearized at iSAM2's
        linearization point ``theta`` (iSAM2 relinearizes all factors of a key when it moves the
        key's ``theta``, so this is its cache), marginal factors as they are."""
        isam = self.ifls.getISAM2()
        theta = isam.getLinearizationPoint()
        graph = isam.getFactorsUnsafe()
        out = gtsam.GaussianFactorGraph()
        for i in range(graph.size()):
            f = graph.at(i)
            if f is not None:
                out.push_back(f.linearize(theta))
        return out

    def residual_gap(self) -> ResidualGap:
        """:class:`ResidualGap` of the window now (see :meth:`linear_system`; marginal factors are linear)."""
        isam = self.ifls.getISAM2()
        theta, est, delta = isam.getLinearizationPoint(), isam.calculateEstimate(), isam.getDelta()
        graph = isam.getFactorsUnsafe()
        gap2 = res2 = 0.0
        ggap, grad = {}, {}
        n = 0
        for i in range(graph.size()):
            f = graph.at(i)
            if f is None or isinstance(f, gtsam.LinearContainerFactor):
                continue
            keys = [int(k) for k in f.keys()]
            lin = _augmented(f, theta)
            A, b = lin[:, :-1], lin[:, -1]
            e_lin = A @ np.concatenate([np.asarray(delta.at(k), float) for k in keys]) - b
            e_cur = -_augmented(self._orig.get(i, f), est)[:, -1]
            g = e_lin - e_cur
            gap2 += float(g @ g)
            res2 += float(e_cur @ e_cur)
            o = 0
            for k in keys:
                d = self.dims[k]
                ggap[k] = ggap.get(k, 0.0) + A[:, o:o + d].T @ g
                grad[k] = grad.get(k, 0.0) + A[:, o:o + d].T @ e_cur
                o += d
            n += 1

        def norm(acc):
            return math.sqrt(sum(float(v @ v) for v in acc.values()))

        return ResidualGap(math.sqrt(gap2), math.sqrt(res2), norm(ggap), norm(grad), n)
