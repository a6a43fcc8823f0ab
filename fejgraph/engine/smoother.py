"""The fixed-lag smoother core: estimation on a window of GTSAM values and factors, with FEJ marginalization.

Everything numerical is GTSAM's C++: values and charts (``gtsam.Values``), linearization
(``NonlinearFactorGraph.linearize``), elimination, marginal factors
(``LinearContainerFactor``), covariances (``gtsam.Marginals``); except where a window holds many
landmark-like keys: there the solve and the covariances use a Schur complement on them
(:mod:`~fejgraph.engine.schur`) and GTSAM's camera factors are evaluated in bulk
(:mod:`~fejgraph.engine.camera_batch`), both checked against GTSAM's. Python keeps the bookkeeping (:class:`~fejgraph.engine.window.Window`):
factor slots (GTSAM's layout: a removed factor leaves a hole; holes are reused first-in
first-out), the first estimates, and which factors touch a first-estimate key.

Variants (:class:`~fejgraph.variants.Variant`), at each marginalization of ``x_M``:

- FEJ: every key of ``x_R`` that has no first estimate and whose type gets one
  (:func:`~fejgraph.engine.value_types.default_has_first_estimate`) records its current
  estimate as its first estimate; from then on all Jacobians of factors on it are evaluated
  there (:mod:`~fejgraph.engine.linearize`), its residuals at the current estimate.
- STANDARD: no first estimates; the prior keeps the Jacobians of time ``k``, every other
  factor is relinearized at the current estimate.
- FIXED: the keys of ``x_R`` are frozen at their estimate (``dx = 0``) and the prior is dropped.
- BATCH: the caller never marginalizes.

Every public mutating call is all-or-nothing: on any exception the window is restored.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from fejgraph.engine.linearize import linearize_window, mixed_point
from fejgraph.engine.dense import DENSE_MAX_DIM, DENSE_NO_SCHUR_MAX_DIM, DenseLayout, DenseSystem, KeyLayout, fej_augmented_hessian
from fejgraph.engine.exact_jacobian import exact_fej_graph
from fejgraph.engine.first_chart import anchor_at_first, retract_in_first_chart
from fejgraph.engine.lm import Damping, GraphSystem, LMResult, LMSettings, levenberg_marquardt
from fejgraph.engine.schur import SchurSystem, schur_layout
from fejgraph.solve import NotPositiveDefinite
from fejgraph.engine.marginalize import SCHUR_MAX_KEYS, check_determined, eliminate_to_priors, schur_prior
from fejgraph.engine.value_types import VECTOR_SPACE_TYPES, default_has_first_estimate
from fejgraph.engine.window import Window
from fejgraph.errors import InvalidMeasurementError, UnderconstrainedError, key_name
from fejgraph.gtsam_smoothers import gtsam_errors
from fejgraph.variants import Variant

__all__ = ["Smoother", "Marginalization"]


@dataclass(frozen=True)
class Marginalization:
    """What :meth:`Smoother.marginalize` did."""

    keys_M: tuple[int, ...]
    keys_R: tuple[int, ...]
    new_first_estimates: tuple[int, ...]
    removed_slots: tuple[int, ...]      #: factor slots that were marginalized (now holes)
    prior_slots: tuple[int, ...]        #: slots of the new marginal factors


class Smoother(Window):
    """A window of values and factors (:class:`~fejgraph.engine.window.Window`); ``optimize``,
    ``marginalize``, ``covariance`` (module docstring)."""

    def __init__(self, variant: Variant = Variant.FEJ, lm: LMSettings = LMSettings(),
                 has_first_estimate=default_has_first_estimate):
        if variant in (Variant.LOCK_BATCH, Variant.LOCK_INCREMENTAL):
            raise ValueError(f"{variant.value} runs GTSAM's own smoothers, not this core")
        self.variant = variant
        self.lm = lm
        super().__init__(has_first_estimate)
        self._damping = Damping()
        self._ordering, self._ordering_keys = None, -1
        self._dense_layout = None
        self._schur_layout = None
        self.schur = True                          #: reduce point keys by a Schur complement (engine.schur)
        self.monitor = None                        #: an ObservabilityMonitor (fejgraph.observability) or None
        #: FEJ: fold the older marginal priors on vector-space keys of a new prior into it (exact, see _fold)
        self.fold_priors = False

    def _changed(self) -> None:
        self._marginals = self._schur_factor = None     # caches of the estimate's information
        super()._changed()

    def _drop_keys(self, keys) -> None:
        super()._drop_keys(keys)
        self._damping.forget(keys)

    def restore(self, snap: dict) -> None:
        super().restore(snap)
        self._dense_layout = None

    # ------------------------------------------------------------------ linearization and optimization
    def linearize(self, values: gtsam.Values | None = None, gradient: bool = True) -> gtsam.GaussianFactorGraph:
        """The FEJ linear system at ``values`` (default: the estimate); see :mod:`fejgraph.engine.linearize`."""
        return linearize_window(self._free_g, self._fe_j, self._fe_h, self.values if values is None else values,
                                self.first, self.dims, gradient)

    def dense(self) -> bool:
        """Solve densely (:mod:`fejgraph.engine.dense`, Cholesky): at most ``DENSE_MAX_DIM`` dimensions, or
        at most ``DENSE_NO_SCHUR_MAX_DIM`` where the Schur path does not apply (a KEEP window whose prior
        covers its landmarks: GTSAM's elimination from Python cost 4.7 ms a solve against 1.2 ms dense
        on EuRoC's 225-270-dimensional windows)."""
        cached = self.__dict__.get("_dense_at")
        if cached is None or cached[0] != self.version:
            n = sum(self.dims.values())
            dense = n <= DENSE_MAX_DIM or (n <= DENSE_NO_SCHUR_MAX_DIM and self._schur_layout_of_window() is None)
            cached = self._dense_at = (self.version, dense)
        return cached[1]

    def system_at(self, values: gtsam.Values):
        """The FEJ linear system at ``values``, dense or as a factor graph (see :meth:`dense`)."""
        # QR (linearSolverType): GTSAM's multifrontal QR on Jacobian-form factors, whatever the size
        # (a dense QR per lambda cost 4x GTSAM's on the 90-dimensional IMU+GPS window); Hessian-form
        # factors (smart factors) have no Jacobian form: Cholesky
        qr = self.lm.qr and not self._fe_h.nrFactors()
        if self.dense() and not qr:
            if self._dense_layout is None or self._dense_layout.version != self.version:
                self._dense_layout = DenseLayout(self, self.version)
            return DenseSystem(self._dense_layout, self._free_g, self._fe_h, values, self.first,
                               self._min_diagonal())
        lay = None if qr else self._schur()
        if lay is not None:
            return SchurSystem(lay, values, self.first, lambda: self._graph_system(values, False),
                               self._min_diagonal())
        return self._graph_system(values, qr)

    def _schur(self):
        """The window's :class:`~fejgraph.engine.schur.SchurLayout` (cached per structure), or ``None``
        where the Schur path does not apply (:func:`~fejgraph.engine.schur.schur_layout`)."""
        if not self.schur or self.dense():
            return None
        return self._schur_layout_of_window()

    def _schur_layout_of_window(self):
        """:func:`~fejgraph.engine.schur.schur_layout` of the window (cached per structure; ``None`` with
        ``schur`` off or where it does not apply), whatever the size."""
        if not self.schur:
            return None
        if self._schur_layout is None or self._schur_layout[0] != self.version:
            self._schur_layout = (self.version, schur_layout(self))
        return self._schur_layout[1]

    def _lm_error(self, values: gtsam.Values) -> float:
        """:meth:`error`, with the batched camera factors of the Schur path evaluated in bulk."""
        if self.lm.qr or self.dense():
            return float(self._all.error(values))
        lay = self._schur()
        e = None if lay is None else lay.error(values)
        return self.error(values) if e is None else e

    def _graph_system(self, values: gtsam.Values, qr: bool) -> GraphSystem:
        lin = self.linearize_exact(values) if qr else self.linearize(values)
        if self._ordering is None or self._ordering_keys != len(self.dims):
            self._ordering = gtsam.Ordering.ColamdGaussianFactorGraph(lin)
            self._ordering_keys = len(self.dims)
        return GraphSystem(lin, self.dims, self.frozen, self._damping, self._ordering, qr, self._min_diagonal())

    def _min_diagonal(self) -> float | None:
        """The diagonal damping's floor (``LMSettings.diagonal_damping``), ``None`` for GTSAM's ``lambda I``."""
        return self.lm.min_diagonal if self.lm.diagonal_damping else None

    def linearize_exact(self, values: gtsam.Values | None = None, graphs=None) -> gtsam.GaussianFactorGraph:
        """The FEJ linear system with every factor in Jacobian form ``(A(x_bar), b(x))``, for QR
        (:mod:`fejgraph.engine.exact_jacobian`); ``graphs``: (free, first-estimate) factor graphs."""
        values = self.values if values is None else values
        free, fe = graphs if graphs is not None else (self._free_g, self._fe_j)
        lin = free.linearize(values)
        if fe.nrFactors():
            lin.push_back(exact_fej_graph(fe.linearize(mixed_point(values, self.first)), fe.linearize(values),
                                          values, self.dims))
        return lin

    def optimize(self, initial_error: float | None = None) -> LMResult:
        """Levenberg-Marquardt from the current estimate (:mod:`fejgraph.engine.lm`); the estimate is updated.
        ``initial_error``: the window's error at the estimate, if the caller has evaluated it. A window
        whose error there is not finite raises :class:`~fejgraph.errors.InvalidMeasurementError` naming
        the first factor whose error is not (a NaN/inf measurement or noise model)."""
        if not self.num_factors():
            return LMResult(0, 0, 0.0, 0.0, self.values)
        self._ordering = None
        if initial_error is None:
            initial_error = self._lm_error(self.values)
        if not np.isfinite(initial_error):
            self._name_non_finite()
        chart_keys = list(self.first_chart)
        retract = None if not chart_keys else (lambda v, dx: retract_in_first_chart(v, dx, self.first, chart_keys))
        res = levenberg_marquardt(self.system_at, self._lm_error, self.values, self.lm, bool(self.dims),
                                  initial_error, retract)
        self.values = res.values
        self._marginals = self._schur_factor = None
        return res

    def _name_non_finite(self) -> None:
        for i, f in enumerate(self.factors):
            if f is None:
                continue
            try:
                e = float(f.error(self.values))
            except RuntimeError as exc:
                e, why = float("nan"), f": {exc}"
            else:
                why = ""
            if not np.isfinite(e):
                raise InvalidMeasurementError(
                    f"factor {type(f).__name__} on {', '.join(key_name(int(k)) for k in f.keys())}: its error at the "
                    f"estimate is not finite (a NaN/inf measurement or a NaN/negative noise sigma){why}")
        raise InvalidMeasurementError("the window's error at the estimate is not finite")

    # ------------------------------------------------------------------ marginalization
    def marginalize(self, keys_M) -> Marginalization:
        """Marginalize ``keys_M`` into marginal factors on their Markov blanket (module docstring). Atomic."""
        with self.transaction():
            return self._marginalize([int(k) for k in keys_M])

    def _marginalize(self, keys_M: list[int]) -> Marginalization:
        for k in keys_M:
            self._check_key(k)
        if self.monitor is not None:
            self.monitor.before(self)
        mset = set(keys_M)
        slots = sorted(self.slots_touching(keys_M))
        keys_R = sorted({k for i in slots for k in self.slot_keys[i]} - mset)
        new_fe: list[int] = []
        if self.variant is Variant.FEJ:
            new_fe = self.record_first_estimates(keys_R)
        priors: list = []
        lin = None
        if slots:
            subs = {id(g): gtsam.NonlinearFactorGraph() for g in (self._free_g, self._fe_j, self._fe_h)}
            for i in slots:
                subs[id(self._graph_of(i))].push_back(self.factors[i])
            qr = self.lm.qr and not subs[id(self._fe_h)].nrFactors()
            keys_Me = [k for k in keys_M if k not in self.frozen]
            if not qr and len(keys_R) <= SCHUR_MAX_KEYS:
                # small blanket: the dense Schur complement (one augmentedHessian, LAPACK)
                lay = KeyLayout(keys_Me + keys_R, self.dims)     # keys_M first: sorted order in a chain
                Hl = fej_augmented_hessian(subs[id(self._free_g)], subs[id(self._fe_j)], subs[id(self._fe_h)],
                                           self.values, self.first, lay)
                out = schur_prior(Hl, keys_Me, keys_R, self.dims, self.values)
                if self.variant is not Variant.FIXED:
                    priors = out
                lin = None
            elif qr:
                lin = self.linearize_exact(self.values, (subs[id(self._free_g)], subs[id(self._fe_j)]))
            else:
                if self._folding():
                    # older priors on the blanket pass through the elimination untouched and are summed
                    # into the new prior with it (eliminate_to_priors): the fold of _fold, in GTSAM's C++
                    folded = self._foldable(keys_R)
                    for i in folded:
                        subs[id(self._free_g)].push_back(self.factors[i])
                    slots = sorted(set(slots) | set(folded))
                lin = linearize_window(subs[id(self._free_g)], subs[id(self._fe_j)], subs[id(self._fe_h)],
                                       self.values, self.first, self.dims)
            if lin is not None:
                check_determined(lin, keys_Me, self.dims)
                if self.variant is not Variant.FIXED and keys_R:
                    priors = eliminate_to_priors(lin, keys_Me, self.values, qr)
        if self.variant is Variant.FIXED:
            self.frozen.update(keys_R)
        if priors and lin is None and self._folding():
            priors, folded = self._fold(priors)
            slots = sorted(set(slots) | set(folded))
        chart_keys = self.first_chart - mset
        if chart_keys:
            priors = [anchor_at_first(p, self.values, self.first, chart_keys) for p in priors]
        removed = self.remove_factors(slots)
        self._drop_keys(keys_M)
        prior_slots = self.add_factors(priors)
        self.prior_slots.update(prior_slots)
        if self.monitor is not None:
            self.monitor.after(self, prior_slots)
        return Marginalization(tuple(keys_M), tuple(keys_R), tuple(new_fe), tuple(removed), tuple(prior_slots))

    def _folding(self) -> bool:
        return self.fold_priors and self.variant is Variant.FEJ and not self.lm.qr

    def _foldable(self, keys) -> list[int]:
        """The marginal priors on ``keys`` only, every key of a vector-space type (see :meth:`_fold`)."""
        keys = set(keys)
        cand = set()
        for k in keys:
            cand |= self.key_slots[k] & self.prior_slots
        return sorted(i for i in cand if set(self.slot_keys[i]) <= keys
                      and all(self.type_of(k) in VECTOR_SPACE_TYPES for k in self.slot_keys[i]))

    def _fold(self, priors: list) -> tuple[list, list[int]]:
        """The new prior with every older marginal prior whose keys it holds, all of a vector-space type,
        added into it (one ``HessianFactor``, GTSAM's sum: information, linear term and constant).

        A ``LinearContainerFactor`` is a quadratic in ``x (-) x_a`` (its anchor ``x_a``); on a vector
        space ``x (-) x_a = (x - x_n) + (x_n - x_a)``, so the older prior, linearized at the new prior's
        anchor ``x_n``, is the same function of ``x``: the sum's error equals the separate errors' sum."""
        fold = self._foldable(int(k) for k in priors[0].keys())
        if not fold:
            return priors, []
        g = gtsam.GaussianFactorGraph()
        g.push_back(priors[0].linearize(self.values))
        for i in fold:
            g.push_back(self.factors[i].linearize(self.values))
        f = gtsam.HessianFactor(g)
        return [gtsam.LinearContainerFactor(f, self.values.extract([int(k) for k in f.keys()]))], fold

    # ------------------------------------------------------------------ covariance
    def covariance(self, key: int) -> np.ndarray:
        """Marginal covariance of ``key`` in its chart at the estimate, from the FEJ information matrix (a
        key of :data:`~fejgraph.engine.first_chart.POINT_BASIS_TYPES` with a first estimate: in the first
        estimate's chart, where its steps are taken, as GTSAM's smoothers give a linearized key's)."""
        key = int(key)
        self._check_key(key)
        if key in self.frozen:
            return np.zeros((self.dims[key], self.dims[key]))
        if not self.key_slots.get(key):
            raise UnderconstrainedError(f"key {key_name(key)} has no factor left in the window (every measurement "
                                        "of it was removed): its covariance is undetermined", (key,))
        lay = self._schur()
        if lay is not None:
            C = self._schur_covariance(lay, key)
            if C is not None:
                return C
        if self._marginals is None:
            lin = self.linearize(gradient=False)
            if self.frozen:
                lin = _without_frozen(lin, self.frozen, self.dims)
            with gtsam_errors(key):
                self._marginals = gtsam.Marginals(lin, self.values)
        with gtsam_errors(key):
            C = np.asarray(self._marginals.marginalCovariance(key))
        return 0.5 * (C + C.T)

    def _schur_covariance(self, lay, key: int) -> np.ndarray | None:
        """``key``'s block of ``H^-1`` from the Schur-reduced factorization (:mod:`fejgraph.engine.schur`),
        ``None`` if the blocks do not factor (then GTSAM's ``Marginals`` names the cause)."""
        if self._schur_factor is None:
            try:
                self._schur_factor = SchurSystem(lay, self.values, self.first, None).system.factorize(0.0)
            except NotPositiveDefinite:
                return None
        red = self._schur_factor
        o = lay.r_offset.get(key)
        if o is not None:
            idx = np.arange(o, o + self.dims[key])
            C = red.reduced_inverse_columns(idx)[idx]
        else:
            C = red.landmark_covariance(lay.e_index[key])
        return 0.5 * (C + C.T)

def _without_frozen(lin: gtsam.GaussianFactorGraph, frozen, dims) -> gtsam.GaussianFactorGraph:
    """``lin`` with the hard constraint ``dx_k = 0`` on every frozen key in it."""
    out = gtsam.GaussianFactorGraph()
    out.push_back(lin)
    present = {int(k) for k in lin.keyVector()}
    for k in frozen:
        if k in present:
            d = dims[k]
            out.push_back(gtsam.JacobianFactor(k, np.eye(d), np.zeros(d), gtsam.noiseModel.Constrained.All(d)))
    return out
