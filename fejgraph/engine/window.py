"""The window of a fixed-lag smoother: GTSAM values and factors in GTSAM's slot layout, with first estimates.

A factor's slot is its index, as in GTSAM's own smoothers: a removed factor leaves a hole, and holes
are reused first-in first-out. Each slot is kept in one of three ``NonlinearFactorGraph`` s by what its
linearization needs (free; on a first-estimate key in Jacobian form; in Hessian form, e.g. smart
factors), and in the graph of all factors. Keys have a value, a
dimension, a GTSAM type (read once), and possibly a first estimate, which never changes while the key is
in the window; a key that leaves (marginalized or discarded) cannot come back. The estimator on the
window is :class:`fejgraph.engine.smoother.Smoother`.
"""
from __future__ import annotations

import contextlib
from collections import deque

import gtsam
import numpy as np

from custom_factors.values import typed_value, value_type
from fejgraph.engine.admission import check_factor_keys, check_known, check_new_keys, check_values_finite
from fejgraph.engine.first_chart import POINT_BASIS_TYPES
from fejgraph.engine.value_types import default_has_first_estimate
from fejgraph.errors import key_name

__all__ = ["Window"]


class Window:
    """Values, first estimates and factor slots (module docstring); ``has_first_estimate(key, type_name)``
    says which keys get a first estimate when asked to record one."""

    def __init__(self, has_first_estimate=default_has_first_estimate):
        self.has_first_estimate = has_first_estimate
        self.values = gtsam.Values()
        self.first = gtsam.Values()
        self.types: dict[int, str] = {}
        self._type_hints: dict = {}              # (symbol character, dim) -> the type its last new key had
        self.dims: dict[int, int] = {}
        self.frozen: set[int] = set()
        self.marginalized: set[int] = set()
        #: keys with a first estimate whose type's tangent basis depends on the point (engine.first_chart)
        self.first_chart: set[int] = set()
        self.factors: list = []                   # slot -> gtsam.NonlinearFactor | None
        self.slot_keys: list = []                 # slot -> tuple of keys | None
        self.key_slots: dict[int, set[int]] = {}
        self.fe_slots: set[int] = set()
        self.prior_slots: set[int] = set()
        self._holes: deque = deque()
        self._rebuild_graphs()

    # ------------------------------------------------------------------ graphs
    # Graphs in GTSAM's slot layout (a hole is a null factor, as in GTSAM's own smoothers): every
    # factor; the free ones; the first-estimate ones in Jacobian form (NoiseModelFactor: Jacobian at
    # the mixed point, residual at the estimate); the first-estimate ones in Hessian form (smart factors).
    # GTSAM's linearization and augmentedJacobian/Hessian skip the holes, so the graphs are used as held.
    def _graph_list(self) -> tuple:
        return (self._all, self._free_g, self._fe_j, self._fe_h)

    def _rebuild_graphs(self) -> None:
        n = len(self.factors)
        self._all, self._free_g, self._fe_j, self._fe_h = (gtsam.NonlinearFactorGraph() for _ in range(4))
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
        self.version = getattr(self, "version", 0) + 1

    def _graph_of(self, i: int) -> gtsam.NonlinearFactorGraph:
        """The graph slot ``i``'s factor is held in (kept per slot by :meth:`_place`)."""
        return self._slot_graph[i]

    def _classify(self, i: int) -> gtsam.NonlinearFactorGraph:
        if i not in self.fe_slots:
            return self._free_g
        return self._fe_j if isinstance(self.factors[i], gtsam.NoiseModelFactor) else self._fe_h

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
        check_known(key, self.dims, self.marginalized)

    # ------------------------------------------------------------------ mutations
    def insert(self, values: gtsam.Values) -> None:
        """Add new keys with their initial estimates (any GTSAM type). A key already in the window raises
        :class:`~fejgraph.errors.DuplicateKeyError`, one marginalized (or discarded) before
        :class:`~fejgraph.errors.MarginalizedKeyError`, a NaN/inf value
        :class:`~fejgraph.errors.InvalidMeasurementError` (``x (-) x`` in its own chart is finite only
        for a finite value); nothing is inserted then."""
        keys = [int(k) for k in values.keys()]
        dims = values.dims()
        check_new_keys(keys, self.dims, self.marginalized)
        check_values_finite(values, keys)
        self.values.insert(values)
        for k in keys:
            self.dims[k] = int(dims[k])
            self.key_slots[k] = set()
        self._changed()

    def add_factors(self, factors) -> list[int]:
        """Add factors (any ``gtsam.NonlinearFactor``) on keys in the window; returns their slots. A factor
        on a key not in the window raises (:func:`~fejgraph.engine.admission.check_factor_keys`) before
        any is added."""
        factors = list(factors)
        keys_of = [tuple(int(k) for k in f.keys()) for f in factors]
        check_factor_keys(factors, self.dims, self.marginalized, keys_of=keys_of)
        slots = []
        for f, keys in zip(factors, keys_of):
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

    def record_first_estimates(self, keys) -> list[int]:
        """Give each of ``keys`` that has none and whose type gets one its estimate as first estimate."""
        new = [k for k in keys if not self.first.exists(k) and self.has_first_estimate(k, self.type_of(k))]
        if not new:
            return []
        moves = {i: self._graph_of(i) for k in new for i in self.key_slots[k]}
        self.first.insert(self.values.extract(new))
        self.first_chart.update(k for k in new if self.types[k] in POINT_BASIS_TYPES)
        for i, old in moves.items():
            if not isinstance(self.factors[i], gtsam.LinearContainerFactor):   # it now touches a first estimate
                self.fe_slots.add(i)
            g = self._slot_graph[i] = self._classify(i)
            if g is not old:
                old.remove(i)
                g.replace(i, self.factors[i])
        self._changed()
        return new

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
                self.first_chart.discard(k)
            self.frozen.discard(k)
            self.types.pop(k, None)
            del self.dims[k], self.key_slots[k]
            self.marginalized.add(k)
        self._changed()

    # ------------------------------------------------------------------ transactions
    def snapshot(self) -> dict:
        """The window's state (``key_slots`` is not copied: :meth:`restore` derives it from ``slot_keys``)."""
        return {"values": gtsam.Values(self.values), "first": gtsam.Values(self.first), "types": dict(self.types),
                "dims": dict(self.dims), "frozen": set(self.frozen), "marginalized": set(self.marginalized),
                "first_chart": set(self.first_chart), "factors": list(self.factors),
                "slot_keys": list(self.slot_keys), "fe_slots": set(self.fe_slots),
                "prior_slots": set(self.prior_slots), "holes": deque(self._holes),
                "retired": set(self.__dict__.get("_retired", ()))}

    def restore(self, snap: dict) -> None:
        self.values, self.first = gtsam.Values(snap["values"]), gtsam.Values(snap["first"])
        self.types, self.dims = dict(snap["types"]), dict(snap["dims"])
        self.frozen, self.marginalized = set(snap["frozen"]), set(snap["marginalized"])
        self.first_chart = set(snap["first_chart"])
        self.factors, self.slot_keys = list(snap["factors"]), list(snap["slot_keys"])
        self.key_slots = {k: set() for k in self.dims}
        for i, ks in enumerate(self.slot_keys):
            for k in ks or ():
                self.key_slots[k].add(i)
        self.fe_slots, self.prior_slots = set(snap["fe_slots"]), set(snap["prior_slots"])
        self._holes = deque(snap["holes"])
        if "_retired" in self.__dict__ or snap["retired"]:      # KEEP's retired poses (engine.marginalize)
            self._retired = set(snap["retired"])
        self._rebuild_graphs()

    @contextlib.contextmanager
    def transaction(self):
        """``with core.transaction(): ...``: on any exception inside, the window is restored, then it re-raises."""
        snap = self.snapshot()
        try:
            yield self
        except BaseException:
            self.restore(snap)
            raise
