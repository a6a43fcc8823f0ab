"""The fixed-lag smoother core: a window of GTSAM values and factors with FEJ marginalization.

Everything numerical is GTSAM's C++: values and charts (``gtsam.Values``), linearization
(``NonlinearFactorGraph.linearize``), elimination, marginal factors
(``LinearContainerFactor``), covariances (``gtsam.Marginals``); except where a window holds many
landmark-like keys: there the solve and the covariances use a Schur complement on them
(:mod:`~fejgraph.engine.schur`) and GTSAM's camera factors are evaluated in bulk
(:mod:`~fejgraph.engine.camera_batch`), both checked against GTSAM's. Python keeps the bookkeeping:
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

import contextlib
from collections import deque
from dataclasses import dataclass

import gtsam
import numpy as np

from fejgraph.engine.linearize import linearize_window, mixed_point
from fejgraph.engine.dense import DENSE_MAX_DIM, DENSE_NO_SCHUR_MAX_DIM, DenseLayout, DenseSystem, KeyLayout, fej_augmented_hessian
from fejgraph.engine.exact_jacobian import exact_fej_graph
from fejgraph.engine.lm import Damping, GraphSystem, LMResult, LMSettings, levenberg_marquardt
from fejgraph.engine.schur import SchurSystem, schur_layout
from fejgraph.solve import NotPositiveDefinite
from fejgraph.engine.marginalize import SCHUR_MAX_KEYS, check_determined, eliminate_to_priors, schur_prior
from fejgraph.engine.value_types import VECTOR_SPACE_TYPES, default_has_first_estimate, typed_value, value_type
from fejgraph.errors import (DuplicateKeyError, InvalidMeasurementError, MarginalizedKeyError, UnderconstrainedError,
                             UnknownKeyError, key_name)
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


class Smoother:
    """A window of values and factors; ``optimize``, ``marginalize``, ``covariance`` (module docstring)."""

    def __init__(self, variant: Variant = Variant.FEJ, lm: LMSettings = LMSettings(),
                 has_first_estimate=default_has_first_estimate):
        if variant in (Variant.LOCK_BATCH, Variant.LOCK_INCREMENTAL):
            raise ValueError(f"{variant.value} runs GTSAM's own smoothers, not this core")
        self.variant = variant
        self.lm = lm
        self.has_first_estimate = has_first_estimate
        self.values = gtsam.Values()
        self.first = gtsam.Values()
        self.types: dict[int, str] = {}
        self._type_hints: dict = {}              # (symbol character, dim) -> the type its last new key had
        self.dims: dict[int, int] = {}
        self.frozen: set[int] = set()
        self.marginalized: set[int] = set()
        self.factors: list = []                   # slot -> gtsam.NonlinearFactor | None
        self.slot_keys: list = []                 # slot -> tuple of keys | None
        self.key_slots: dict[int, set[int]] = {}
        self.fe_slots: set[int] = set()
        self.prior_slots: set[int] = set()
        self._holes: deque = deque()
        self._damping = Damping()
        self._ordering, self._ordering_keys = None, -1
        self._dense_layout = None
        self._schur_layout = None
        self.schur = True                          #: reduce point keys by a Schur complement (engine.schur)
        self.monitor = None                        #: an ObservabilityMonitor (fejgraph.observability) or None
        #: FEJ: fold the older marginal priors on vector-space keys of a new prior into it (exact, see _fold)
        self.fold_priors = False
        self._rebuild_graphs()

    # ------------------------------------------------------------------ graphs
    # Graphs in GTSAM's slot layout (a hole is a null factor, as in GTSAM's own smoothers): every
    # factor; the free ones; the first-estimate ones in Jacobian form (NoiseModelFactor) with some
    # key without a first estimate (relinearized at the mixed point every iteration) and with all
    # keys at first estimates (their Jacobian is constant: linearized once per structure); the
    # first-estimate ones in Hessian form (smart factors).
    def _graph_list(self) -> tuple:
        return (self._all, self._free_g, self._fe_j, self._fe_a, self._fe_h)

    def _rebuild_graphs(self) -> None:
        n = len(self.factors)
        self._all, self._free_g, self._fe_j, self._fe_a, self._fe_h = (gtsam.NonlinearFactorGraph() for _ in range(5))
        for g in self._graph_list():
            g.resize(n)
        self._slot_graph = [None] * n
        for i, f in enumerate(self.factors):
            if f is not None:
                self._all.replace(i, f)
                g = self._slot_graph[i] = self._classify(i)
                g.replace(i, f)
        self._changed()

    def _changed(self) -> None:
        """The structure changed (factors, keys or first estimates): caches built on it are stale."""
        self._marginals = self._schur_factor = None
        self.version = getattr(self, "version", 0) + 1

    def _graph_of(self, i: int) -> gtsam.NonlinearFactorGraph:
        """The graph slot ``i``'s factor is held in (kept per slot by :meth:`_place`)."""
        return self._slot_graph[i]

    def _classify(self, i: int) -> gtsam.NonlinearFactorGraph:
        if i not in self.fe_slots:
            return self._free_g
        if not isinstance(self.factors[i], gtsam.NoiseModelFactor):
            return self._fe_h
        return self._fe_a if all(self.first.exists(k) for k in self.slot_keys[i]) else self._fe_j

    def _place(self, i: int, f) -> None:
        if i >= self._all.size():
            for g in self._graph_list():
                g.resize(i + 1)
        if i >= len(self._slot_graph):
            self._slot_graph.extend([None] * (i + 1 - len(self._slot_graph)))
        if self._touches_first_estimate(i):
            self.fe_slots.add(i)
        self._all.replace(i, f)
        g = self._slot_graph[i] = self._classify(i)
        g.replace(i, f)

    def _touches_first_estimate(self, i: int) -> bool:
        """Factor ``i`` has a key with a first estimate (marginal priors never: their Jacobian is constant)."""
        if not self.first.size() or isinstance(self.factors[i], gtsam.LinearContainerFactor):
            return False
        return any(self.first.exists(k) for k in self.slot_keys[i])

    # ------------------------------------------------------------------ queries
    def keys(self) -> list[int]:
        return list(self.dims)

    def exists(self, key: int) -> bool:
        return key in self.dims

    def num_factors(self) -> int:
        return len(self.factors) - len(self._holes)

    def graph(self) -> gtsam.NonlinearFactorGraph:
        """All active factors (compact: no holes)."""
        return self._all

    def error(self, values: gtsam.Values | None = None) -> float:
        """GTSAM's nonlinear error ``0.5 sum ||e||^2`` (robust: the loss) at ``values`` (default: the estimate)."""
        return float(self._all.error(self.values if values is None else values))

    def linearization_point(self) -> gtsam.Values:
        """Where the Jacobians are evaluated: each key's first estimate if it has one, else its estimate."""
        lp = gtsam.Values(self.values)
        if self.first.size():
            lp.update(self.first)
        return lp

    def neighbors(self, keys) -> set[int]:
        out: set[int] = set()
        for k in keys:
            for i in self.key_slots.get(int(k), ()):
                out.update(self.slot_keys[i])
        return out - {int(k) for k in keys}

    def slots_touching(self, keys) -> set[int]:
        out: set[int] = set()
        for k in keys:
            out |= self.key_slots.get(int(k), set())
        return out

    def type_of(self, key: int) -> str:
        """The GTSAM type name of ``key``'s value (read once, on first use).

        A key's type is first guessed from the keys of the same symbol character and dimension seen
        before, and confirmed by its typed accessor (a type-mismatch exception from GTSAM costs far
        more than a read); a 2- or 3-vector confirmed this way keeps the guessed name (``Point3`` or
        ``Vector``: GTSAM reads either as the other)."""
        t = self.types.get(key)
        if t is None:
            self._check_key(key)
            d = self.dims[key]
            hint = self._type_hints.get((key >> 56, d))
            if hint is not None:
                try:
                    getattr(self.values, f"at{hint}")(key)
                    t = hint
                except (RuntimeError, AttributeError, TypeError):
                    pass
            if t is None:
                t = value_type(self.values, key, d)
                self._type_hints[(key >> 56, d)] = t
            self.types[key] = t
        return t

    def estimate(self, key: int):
        """The estimate of ``key`` as its GTSAM type (``Pose3``, ``NavState``, a numpy vector for
        ``Point3`` and ``Vector``, ...); an unknown key raises :class:`~fejgraph.errors.UnknownKeyError`."""
        key = int(key)
        self._check_key(key)
        return typed_value(self.values, key, self.type_of(key))

    def _check_key(self, key: int) -> None:
        if key not in self.dims:
            if key in self.marginalized:
                raise MarginalizedKeyError(f"key {key_name(key)} was marginalized out of the window")
            raise UnknownKeyError(f"key {key_name(key)} has no value in the smoother")

    # ------------------------------------------------------------------ mutations
    def insert(self, values: gtsam.Values) -> None:
        """Add new keys with their initial estimates (any GTSAM type). A key already in the window raises
        :class:`~fejgraph.errors.DuplicateKeyError`, one marginalized (or discarded) before
        :class:`~fejgraph.errors.MarginalizedKeyError`, a NaN/inf value
        :class:`~fejgraph.errors.InvalidMeasurementError` (``x (-) x`` in its own chart is finite only
        for a finite value); nothing is inserted then."""
        keys = [int(k) for k in values.keys()]
        dims = values.dims()
        for k in keys:
            if k in self.dims:
                raise DuplicateKeyError(f"key {key_name(k)} already has a value in the smoother")
            if k in self.marginalized:
                raise MarginalizedKeyError(f"key {key_name(k)} was marginalized out of the window and cannot be "
                                           "inserted again")
        d = values.localCoordinates(values)
        if not np.isfinite(d.vector()).all():
            bad = next(k for k in keys if not np.all(np.isfinite(d.at(k))))
            raise InvalidMeasurementError(f"value of key {key_name(bad)} is not finite (NaN or inf)")
        self.values.insert(values)
        for k in keys:
            self.dims[k] = int(dims[k])
            self.key_slots[k] = set()
        self._changed()

    def add_factors(self, factors) -> list[int]:
        """Add factors (any ``gtsam.NonlinearFactor``) on keys in the window; returns their slots."""
        slots = []
        for f in factors:
            keys = tuple(int(k) for k in f.keys())
            for k in keys:
                if k not in self.dims:
                    if k in self.marginalized:
                        raise MarginalizedKeyError(f"factor {type(f).__name__} on key {key_name(k)}, which was "
                                                   "already marginalized")
                    raise UnknownKeyError(f"factor {type(f).__name__} on key {key_name(k)}, which has no value")
            if self._holes:
                i = self._holes.popleft()
                self.factors[i], self.slot_keys[i] = f, keys
            else:
                i = len(self.factors)
                self.factors.append(f)
                self.slot_keys.append(keys)
            for k in keys:
                self.key_slots[k].add(i)
            self._place(i, f)
            slots.append(i)
        self._changed()
        return slots

    def freeze(self, keys) -> None:
        """Hold ``keys`` at their estimate (``dx = 0`` in every step: the FIXED variant's rule); the
        window's cached layouts follow. Unknown keys raise :class:`~fejgraph.errors.UnknownKeyError`."""
        ks = [int(k) for k in keys]
        for k in ks:
            self._check_key(k)
        self.frozen.update(ks)
        self._changed()

    def thaw(self, keys) -> None:
        """Let ``keys`` move again (the inverse of :meth:`freeze`; keys not frozen are ignored)."""
        self.frozen.difference_update(int(k) for k in keys)
        self._changed()

    def remove_factors(self, slots) -> list[int]:
        """Remove the factors at ``slots`` (holes ignored); returns the slots removed."""
        done = []
        for i in sorted({int(i) for i in slots}):
            if i < 0 or i >= len(self.factors):
                raise IndexError(f"factor slot {i} does not exist (0..{len(self.factors) - 1})")
            if self.factors[i] is None:
                continue
            for k in self.slot_keys[i]:
                self.key_slots[k].discard(i)
            self._all.remove(i)
            self._slot_graph[i].remove(i)
            self.factors[i] = self.slot_keys[i] = self._slot_graph[i] = None
            self.fe_slots.discard(i)
            self.prior_slots.discard(i)
            self._holes.append(i)
            done.append(i)
        self._changed()
        return done

    # ------------------------------------------------------------------ linearization and optimization
    def linearize(self, values: gtsam.Values | None = None, gradient: bool = True) -> gtsam.GaussianFactorGraph:
        """The FEJ linear system at ``values`` (default: the estimate); see :mod:`fejgraph.engine.linearize`."""
        fe_j = self._fe_j
        if self._fe_a.nrFactors():
            fe_j = gtsam.NonlinearFactorGraph()
            fe_j.push_back(self._fe_j)
            fe_j.push_back(self._fe_a)
        return linearize_window(self._free_g, fe_j, self._fe_h, self.values if values is None else values,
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
        free, fe = graphs if graphs is not None else (self._free_g, self._fe_both())
        lin = free.linearize(values)
        if fe.nrFactors():
            lin.push_back(exact_fej_graph(fe.linearize(mixed_point(values, self.first)), fe.linearize(values),
                                          values, self.dims))
        return lin

    def _fe_both(self) -> gtsam.NonlinearFactorGraph:
        """The first-estimate factors in Jacobian form in slot order, without holes (cached per structure)."""
        cached = self.__dict__.get("_fe_compact")
        if cached is not None and cached[0] == self.version:
            return cached[1]
        g = gtsam.NonlinearFactorGraph()
        for i in sorted(self.fe_slots):
            if self._slot_graph[i] is not self._fe_h:
                g.push_back(self.factors[i])
        self._fe_compact = (self.version, g)
        return g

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
        res = levenberg_marquardt(self.system_at, self._lm_error, self.values, self.lm, bool(self.dims),
                                  initial_error)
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
    def record_first_estimates(self, keys) -> list[int]:
        """Give each of ``keys`` that has none and whose type gets one its estimate as first estimate."""
        new = [k for k in keys if not self.first.exists(k) and self.has_first_estimate(k, self.type_of(k))]
        if not new:
            return []
        moves = {i: self._graph_of(i) for k in new for i in self.key_slots[k]}
        self.first.insert(self.values.extract(new))
        for i, old in moves.items():
            if not isinstance(self.factors[i], gtsam.LinearContainerFactor):   # it now touches a first estimate
                self.fe_slots.add(i)
            g = self._slot_graph[i] = self._classify(i)
            if g is not old:
                old.remove(i)
                g.replace(i, self.factors[i])
        self._changed()
        return new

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
            subs[id(self._fe_a)] = subs[id(self._fe_j)]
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

    def discard(self, keys) -> list[int]:
        """Remove ``keys`` and every factor on them without marginalizing (their information is dropped);
        they count as marginalized. Returns the factor slots removed."""
        keys = [int(k) for k in keys]
        for k in keys:
            self._check_key(k)
        removed = self.remove_factors(self.slots_touching(keys))
        self._drop_keys(keys)
        return removed

    def _drop_keys(self, keys) -> None:
        for k in keys:
            if self.key_slots.get(k):
                raise RuntimeError(f"key {key_name(k)} still has factors")  # internal invariant
            self.values.erase(k)
            if self.first.exists(k):
                self.first.erase(k)
            self.frozen.discard(k)
            self.types.pop(k, None)
            del self.dims[k], self.key_slots[k]
            self.marginalized.add(k)
        self._damping.forget(keys)
        self._changed()

    # ------------------------------------------------------------------ covariance
    def covariance(self, key: int) -> np.ndarray:
        """Marginal covariance of ``key`` in its chart at the estimate, from the FEJ information matrix."""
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

    # ------------------------------------------------------------------ transactions
    def snapshot(self) -> dict:
        return {"values": gtsam.Values(self.values), "first": gtsam.Values(self.first), "types": dict(self.types),
                "dims": dict(self.dims), "frozen": set(self.frozen), "marginalized": set(self.marginalized),
                "factors": list(self.factors), "slot_keys": list(self.slot_keys),
                "key_slots": {k: set(v) for k, v in self.key_slots.items()}, "fe_slots": set(self.fe_slots),
                "prior_slots": set(self.prior_slots), "holes": deque(self._holes),
                "retired": set(self.__dict__.get("_retired", ()))}

    def restore(self, snap: dict) -> None:
        self.values, self.first = gtsam.Values(snap["values"]), gtsam.Values(snap["first"])
        self.types, self.dims = dict(snap["types"]), dict(snap["dims"])
        self.frozen, self.marginalized = set(snap["frozen"]), set(snap["marginalized"])
        self.factors, self.slot_keys = list(snap["factors"]), list(snap["slot_keys"])
        self.key_slots = {k: set(v) for k, v in snap["key_slots"].items()}
        self.fe_slots, self.prior_slots = set(snap["fe_slots"]), set(snap["prior_slots"])
        self._holes = deque(snap["holes"])
        if "_retired" in self.__dict__ or snap["retired"]:      # KEEP's retired poses (engine.marginalize)
            self._retired = set(snap["retired"])
        self._rebuild_graphs()
        self._dense_layout = None

    @contextlib.contextmanager
    def transaction(self):
        """``with core.transaction(): ...``: on any exception inside, the window is restored, then it re-raises."""
        snap = self.snapshot()
        try:
            yield self
        except BaseException:
            self.restore(snap)
            raise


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
