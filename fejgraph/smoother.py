"""The fixed-lag smoother: Levenberg-Marquardt over a window with batched mixed-point linearization.

Per iteration every factor type's kernel runs once on all its factors
(:mod:`fejgraph.linearize`); the damped normal equations
``(H + lambda diag(H)) dx = -g`` are solved with a sparse LU, and the step is
accepted when the true cost (residuals at the current estimate) decreases.
Marginalization eliminates ``x_M`` from the linearization of every factor that
touches it into a :class:`~fejgraph.prior.LinearPrior` over the Markov blanket
``x_R`` (Dong-Si & Mourikis eq. 11-18; Chen et al. eq. 34-43). The variant
decides what happens to ``x_R``:

* FEJ: keys of ``x_R`` that lie in the unobservable subspace (poses, points,
  velocities; not biases) get a first estimate; from then on every Jacobian
  involving them is evaluated there, the residual at the current estimate.
* STANDARD: nothing; Jacobians stay at the current estimate.
* FIXED: ``x_R`` is frozen at its value; the prior on it is then constant and dropped.
* BATCH: the caller never marginalizes.
"""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from custom_factors.lie import se3_inv
from fejgraph._lie_kernels import se3_exp_batch, se3_log_batch
from fejgraph.solve import BlockSystem, NotPositiveDefinite, dense_columns

from fejgraph.errors import (MarginalizedKeyError, UnderconstrainedError, UnknownKeyError, key_name)
from fejgraph.linearize import FactorGroup, prior_error, validate_new_factors
from fejgraph.prior import LinearPrior, eliminate
from fejgraph.robust import robust_kernel
from fejgraph.state import KIND_DIM, POINT, POSE, State, retract, to_gtsam
from fejgraph.variants import Variant

FEJ_KINDS = ("Pose3", "Point3")  # biases are never frozen (Chen et al., Alg. 1)


@dataclass(frozen=True)
class SmootherParams:
    """Levenberg-Marquardt settings."""

    max_iterations: int = 10          #: LM iterations per ``optimize``
    lambda_initial: float = 1e-5      #: initial damping (relative to diag(H))
    lambda_factor: float = 10.0       #: damping increase/decrease factor
    lambda_max: float = 1e10          #: give up on a step beyond this damping
    relative_tol: float = 1e-5        #: stop when the cost decreases by less than this fraction (GTSAM's default)
    absolute_tol: float = 1e-10       #: stop when the cost decreases by less than this

    def __post_init__(self):
        from fejgraph.validation import check_numbers
        check_numbers(self, positive=("max_iterations", "lambda_initial", "lambda_factor", "lambda_max"),
                      non_negative=("relative_tol", "absolute_tol"))


@dataclass
class _PriorLayout:
    prior: LinearPrior
    per_kind: list            #: (kind, slots, x_hat stacked (its inverse for poses), positions in the prior's columns)
    idx: np.ndarray | None    #: system columns of the prior's free keys (None: all frozen)
    A_free: np.ndarray | None  #: the prior's columns of those keys
    AtA: np.ndarray | None     #: A_free^T A_free


@dataclass
class _NativeBatch:
    """Native factors of one signature, linearized together (see ``SlidingWindowSmoother._native_batches``)."""

    dims: tuple               #: key dimensions
    factors: list             #: (factor, noise model, mixed point is the current estimate)
    rows: list                #: column offsets of each factor's keys (-1: frozen)
    offsets: np.ndarray | None = None
    cuts: list | None = None  #: column ranges of the keys in a factor's Jacobian
    cols: np.ndarray | None = None  #: system columns (BlockSystem.add_dense_rows), None: add_blocks


@dataclass
class OptimizeResult:
    iterations: int
    error_before: float
    error_after: float
    wall_ms: float


@dataclass
class MarginalizationResult:
    keys_M: tuple
    keys_R: tuple
    new_first_estimates: tuple
    prior_rows: int
    wall_ms: float


class SlidingWindowSmoother:
    """Sliding-window smoother with FEJ/STANDARD/FIXED marginalization (BATCH when never marginalized).

    Factors are added in batches per kernel (:meth:`add_factors`) or as native GTSAM
    factors (:meth:`add_native_factor`, linearized by GTSAM at the mixed point).
    """

    def __init__(self, variant: Variant = Variant.FEJ, params: SmootherParams = SmootherParams()):
        if variant.is_gtsam:
            raise ValueError(f"{variant.value} runs GTSAM's own smoothers; see fejgraph.gtsam_smoothers")
        self.variant, self.params = variant, params
        self.state = State()
        self.groups: dict[int, FactorGroup] = {}
        self.native: list[tuple[object, tuple]] = []
        self.priors: list[LinearPrior] = []
        self.marginalized: set[int] = set()
        #: cost that marginalization left unexplained (sum over eliminations); added to reported errors only
        self.marginal_constant = 0.0
        self._zero, self._zero_kinds = gtsam.Values(), {}  # see _zero_values
        self.monitor = None  #: an ObservabilityMonitor (fejgraph.observability), told of every marginalization
        self._changed()

    # ------------------------------------------------------------------ building
    @property
    def fej(self) -> bool:
        return self.variant.uses_fej

    def insert(self, key: int, value) -> None:
        """Add a variable (gtsam.Pose3, 3-vector, or imuBias.ConstantBias)."""
        if key in self.marginalized:
            raise MarginalizedKeyError(f"key {key_name(key)} was marginalized and cannot be inserted again")
        self.state.insert(key, value)
        self._changed()

    def _check_keys(self, keys) -> None:
        for k in np.unique(np.asarray(keys).ravel()):
            k = int(k)
            if k in self.marginalized:
                raise MarginalizedKeyError(f"factor on key {key_name(k)}, which was already marginalized")
            if k not in self.state:
                raise UnknownKeyError(f"factor on key {key_name(k)}, which has no value in the smoother")

    def add_factors(self, kernel, keys, meas: dict, sigma, robust=None) -> None:
        """Add N factors of one kernel: ``keys`` (N, k), ``meas`` dict of (N, ...), ``sigma`` scalar, (m,) or (N, m, m) sqrt info.

        ``robust``: ``None`` (Gaussian), ``"huber"`` / ``"cauchy"`` (threshold ``sqrt(chi2.ppf(0.95, m))``
        on the whitened residual norm) or a :class:`fejgraph.robust.Huber` / ``Cauchy`` instance. Robust
        factors are reweighted at every iteration from their residual at the current estimate, the
        weight scaling the whitened residual and the mixed-point Jacobian alike (:mod:`fejgraph.robust`).
        Factors of one kernel with different ``robust`` settings form separate groups.
        """
        keys = np.asarray(keys, dtype=np.int64).reshape(-1, len(kernel.key_types))
        meas = {k: np.asarray(v, dtype=float).reshape((len(keys),) + np.shape(v)[1:]) if np.ndim(v) else np.full(len(keys), float(v))
                for k, v in meas.items()}
        if not len(keys):
            return
        self._check_keys(keys)
        validate_new_factors(kernel, keys, meas, self.state)
        m = kernel.residual_dim
        robust = robust_kernel(robust, m)
        if np.ndim(sigma) == 3:
            W = np.asarray(sigma, dtype=float)
        else:
            s = np.broadcast_to(np.asarray(sigma, dtype=float), (m,))
            W = np.broadcast_to(np.diag(1.0 / s), (len(keys), m, m)).copy()
        gid = id(kernel) if robust is None else (id(kernel), robust)
        grp = self.groups.get(gid)
        if grp is None:
            self.groups[gid] = FactorGroup(kernel, keys, meas, W, robust=robust)
        else:
            grp.append(keys, meas, W)
        self._changed()

    def add_native_factor(self, factor) -> None:
        """Add any GTSAM NoiseModelFactor; it gets FEJ semantics (whitened error at current values, Jacobian at the mixed point)."""
        keys = tuple(int(k) for k in factor.keys())
        self._check_keys(keys)
        self.native.append((factor, keys))
        self._changed()

    def add_prior(self, prior: LinearPrior) -> None:
        self._check_keys(prior.keys)
        self.priors.append(prior)
        self._changed()

    def _changed(self) -> None:
        self._offsets = None
        self._cov_cache = None
        self._group_offsets: dict[int, np.ndarray] = {}
        self._kind_steps = None
        self._prior_cache: dict[int, _PriorLayout] = {}
        self._prior_static = self._pruned(getattr(self, "_prior_static", {}), getattr(self, "priors", ()))
        self._native_lay = None
        self._native_batch_list = None
        self._coupling_cache: dict = {}  # see BlockSystem.finalize
        self._native_key_list = None
        self._native_fe = None
        self._cost_prior_errors = None
        self._native_cuts = self._pruned(getattr(self, "_native_cuts", {}), getattr(self, "native", ()), native=True)

    @staticmethod
    def _pruned(cache: dict, objects, native: bool = False) -> dict:
        """A cache keyed by ``id(obj)`` without the entries of objects no longer among ``objects`` (priors, or
        native ``(factor, keys)`` pairs), once it holds a few more entries than there are objects.

        Every entry holds its object and is checked by identity where it is used, so a stale entry
        is never used and an id cannot be reused while it is kept: pruning only bounds the memory,
        and is skipped on the many structure changes that remove nothing (inserts, added factors).
        """
        if len(cache) <= len(objects) + 4:
            return cache
        live = {id(o[0]) if native else id(o) for o in objects}
        return {i: v for i, v in cache.items() if i in live}

    # ------------------------------------------------------------------ queries
    def keys(self) -> list[int]:
        return self.state.keys()

    def exists(self, key: int) -> bool:
        return key in self.state

    def estimate(self, key: int):
        """Current estimate as a GTSAM type (Pose3, numpy 3-vector, ConstantBias)."""
        return self.state.gtsam_value(key)

    def first_estimate(self, key: int):
        fe = self.state.first_estimate(key)
        return None if fe is None else to_gtsam(fe, self.state.kind(key))

    def num_factors(self) -> int:
        return sum(len(g) for g in self.groups.values()) + len(self.native) + len(self.priors)

    # ------------------------------------------------------------------ linearization
    def _free_offsets(self) -> tuple[dict, int]:
        """Column offset of every free key: keys of marginal priors first, eliminable landmarks last (see :mod:`fejgraph.solve`)."""
        if self._offsets is None:
            elim = self._eliminable()
            offs, d = {}, 0
            # the marginal priors' keys first, in the prior's column order: a prior's free columns are
            # then one contiguous block of the reduced system (added by slicing, see BlockSystem.add_dense)
            for prior in self.priors:
                for k in prior.keys:
                    if k not in offs and k not in self.state.frozen:
                        offs[k] = d
                        d += KIND_DIM[self.state.kind(k)]
            for k, (kind, _) in self.state.slot.items():
                if k in self.state.frozen or k in elim or k in offs:
                    continue
                offs[k] = d
                d += KIND_DIM[kind]
            blocks = []
            for k in self.state.slot:
                if k in elim:
                    offs[k] = d
                    blocks.append(d + np.arange(3))
                    d += 3
            self._offsets = (offs, d)
            self._elim_blocks = np.asarray(blocks, np.int64).reshape(-1, 3)
        return self._offsets

    def _eliminable(self) -> set[int]:
        """Free Point3 keys whose information block is decoupled from every other point."""
        st = self.state
        cand = {k for k, (kind, _) in st.slot.items() if kind == POINT and k not in st.frozen}
        for _, keys in self.native:
            cand.difference_update(keys)
        for p in self.priors:
            cand.difference_update(p.keys)
        for g in self.groups.values():
            cols = [j for j, kd in enumerate(g.kernel.key_types) if kd == POINT]
            if len(cols) > 1 and len(g):
                cand.difference_update(int(k) for k in np.unique(g.keys[:, cols]))
        return cand

    def _linearize(self, native: tuple | None = None, prior_errors: list | None = None) -> BlockSystem:
        """Linearize every factor (one kernel call per factor type) into a finalized :class:`BlockSystem`.

        ``native``: the native factors' values at the current estimate (:meth:`_native_now`) if the caller
        has them; ``prior_errors``: the priors' errors there (recorded by :meth:`_cost` at this point)."""
        offs, dim = self._free_offsets()
        n_e = len(self._elim_blocks)
        sysm = BlockSystem(dim - 3 * n_e, n_e)
        for gid, grp in self.groups.items():
            if len(grp):
                e, H = grp.evaluate(self.state, self.fej)
                sysm.add_blocks(self._offsets_of(gid, grp), e, H)
        if self.native:
            self._add_native(sysm, None if native is None else native[1])
        if prior_errors is not None and len(prior_errors) != len(self.priors):
            prior_errors = None
        for i, prior in enumerate(self.priors):
            lay = self._prior_layout(prior)
            e = self._prior_error(lay) if prior_errors is None else prior_errors[i]
            if lay.idx is not None:
                sysm.add_dense(lay.idx, lay.A_free, e, lay.AtA)
            else:
                sysm.cost += float(e @ e)
        sysm.finalize(self._coupling_cache)
        return sysm

    def _add_native(self, sysm: BlockSystem, cur: gtsam.Values | None) -> None:
        """Linearize the native factors into ``sysm``: one gtsam.Values for all of them (current and mixed
        point), and one accumulation per factor signature (residual and key dims) instead of one per factor
        (batches of :meth:`_native_batches`)."""
        cur, lin, _ = self._native_values(cur)
        for batch in self._native_batches():
            es, As = [], []
            for factor, model, at_cur in batch.factors:
                e, A = self._native_jacobian(factor, cur, lin, at_cur, model)
                es.append(e)
                As.append(A)
            e, J = np.stack(es), np.stack(As)
            if batch.cols is not None:
                sysm.add_dense_rows(batch.cols, J, e)
            else:
                cuts = batch.cuts
                sysm.add_blocks(batch.offsets, e, [np.ascontiguousarray(J[:, :, cuts[a]:cuts[a + 1]])
                                                   for a in range(len(cuts) - 1)])

    def _native_batches(self) -> list["_NativeBatch"]:
        """The native factors grouped by signature (residual dim, key dims) in first-seen order (cached per
        structure), with what their linearization needs: noise model, whether the mixed point of their keys
        is the current estimate, column offsets, and the system columns of factors on reduced columns only
        (they go to :meth:`BlockSystem.add_dense_rows`; the others, e.g. (pose, point) factors, to
        :meth:`BlockSystem.add_blocks`, exactly as if their blocks had been added one key at a time)."""
        if self._native_batch_list is None:
            offs, dim = self._free_offsets()
            n_r = dim - 3 * len(self._elim_blocks)
            fe = self._native_fe_keys()
            batches: dict[tuple, _NativeBatch] = {}
            for factor, keys in self.native:
                dims = tuple(KIND_DIM[self.state.kind(k)] for k in keys)
                b = batches.get((int(factor.dim()),) + dims)
                if b is None:
                    b = batches[(int(factor.dim()),) + dims] = _NativeBatch(dims, [], [])
                b.factors.append((factor, factor.noiseModel(), not fe.intersection(keys)))
                b.rows.append([offs.get(k, -1) for k in keys])
            for b in batches.values():
                b.offsets = np.asarray(b.rows, np.int64)
                b.cuts = np.cumsum((0,) + b.dims).tolist()
                pose_point = b.dims == (6, 3)  # add_blocks' compiled (pose, point) path
                if not pose_point and not (b.offsets >= n_r).any():
                    b.cols = np.ascontiguousarray(dense_columns(b.offsets, b.dims), np.int64)
            self._native_batch_list = list(batches.values())
        return self._native_batch_list

    def _prior_layout(self, prior: LinearPrior) -> "_PriorLayout":
        """Per prior: the slots and linearization points of its keys per kind, its free columns in the
        system and the constant information ``A_f^T A_f`` of those columns.

        Cached until the structure changes (column offsets); the per-kind gather and ``A_f^T A_f``
        are kept for the prior's lifetime (while its keys keep their slots and the same keys are free).
        """
        lay = self._prior_cache.get(id(prior))
        if lay is not None and lay.prior is prior:
            return lay
        st = self.state
        static = self._prior_static.get(id(prior))
        if static is None or static[0] is not prior or any(st.slot.get(k) != ks for k, ks in static[2]):
            kinds = [st.kind(k) for k in prior.keys]
            slices = prior.column_slices()
            per_kind = []
            for kind in dict.fromkeys(kinds):
                sel = [i for i, kd in enumerate(kinds) if kd == kind]
                x0 = np.stack([prior.lin_point[prior.keys[i]] for i in sel])
                per_kind.append((kind, st.slots([prior.keys[i] for i in sel]),
                                 se3_inv(x0) if kind == POSE else x0,  # local(POSE) = Log(x0^-1 x)
                                 np.concatenate([np.arange(slices[i].start, slices[i].stop) for i in sel])))
            dims = np.asarray(prior.dims, np.int64)
            static = (prior, per_kind, [(k, st.slot[k]) for k in prior.keys], {}, dims, np.cumsum(dims) - dims)
            self._prior_static[id(prior)] = static
        offs, _ = self._free_offsets()
        dims, starts = static[4], static[5]
        off = np.fromiter((offs.get(k, -1) for k in prior.keys), np.int64, count=len(prior.keys))
        free = off >= 0
        if free.any():
            d = dims[free]
            within = np.arange(int(d.sum())) - np.repeat(np.cumsum(d) - d, d)  # 0 .. dim-1 within each free key
            idx = np.repeat(off[free], d) + within
            key = free.tobytes()
            info = static[3].get(key)
            if info is None:
                A_free = np.ascontiguousarray(prior.A[:, np.repeat(starts[free], d) + within])
                info = static[3][key] = (A_free, A_free.T @ A_free)
            lay = _PriorLayout(prior, static[1], idx, *info)
        else:
            lay = _PriorLayout(prior, static[1], None, None, None)
        self._prior_cache[id(prior)] = lay
        return lay

    def _prior_error(self, lay: "_PriorLayout", cand: dict | None = None) -> np.ndarray:
        """:func:`fejgraph.linearize.prior_error` at the current values (or a candidate), from the cached layout."""
        prior = lay.prior
        if not lay.per_kind:
            return prior.b.copy()
        dx = np.empty(prior.A.shape[1])
        for kind, slots, x0, pos in lay.per_kind:
            src = self.state._arr[kind].value if cand is None else cand.get(kind, self.state._arr[kind].value)
            # as state.local: Log(x0^-1 x) for poses (x0^-1 cached), x - x0 otherwise
            dx[pos] = (se3_log_batch(x0 @ src[slots]) if kind == POSE else src[slots] - x0).reshape(-1)
        return prior.b + prior.A @ dx

    def _offsets_of(self, gid: int, grp: FactorGroup) -> np.ndarray:
        """Column offsets (N, k) of a group's keys, -1 for frozen keys (cached per structure)."""
        out = self._group_offsets.get(gid)
        if out is None:
            offs, _ = self._free_offsets()
            lookup = {}
            for kind in set(grp.kernel.key_types):
                n = len(self.state._arr[kind].used)
                lk = -np.ones(n, np.int64)
                for k, (kd, s) in self.state.slot.items():
                    if kd == kind and k in offs:
                        lk[s] = offs[k]
                lookup[kind] = lk
            sl = grp.slots(self.state)
            out = np.stack([lookup[kind][sl[:, j]] for j, kind in enumerate(grp.kernel.key_types)], axis=1) \
                if len(grp) else np.zeros((0, len(grp.kernel.key_types)), np.int64)
            self._group_offsets[gid] = out
        return out

    def _native_keys(self) -> list[int]:
        """The keys of all native factors, each once (in first-seen order; cached per structure)."""
        if self._native_key_list is None:
            self._native_key_list = list(dict.fromkeys(k for _, keys in self.native for k in keys))
        return self._native_key_list

    def _native_values(self, cur: gtsam.Values | None = None) -> tuple[gtsam.Values, gtsam.Values, set]:
        """One gtsam.Values over every native factor's keys at the current estimate (``cur`` if given), one at
        the mixed point, and the keys where the two differ (those with a first estimate).

        Without ``cur`` the current values come from :meth:`_native_now` (the values the optimizer
        uses; a ``ConstantBias`` inserted key by key costs ~20 us in pybind's overload resolution)."""
        if cur is None:
            cur = self._native_now()[1]
        if not self.fej:
            return cur, cur, set()
        fe = self._native_fe_keys()
        if not fe:
            return cur, cur, set()
        lin = gtsam.Values(cur)
        lin.update(self._native_fe[1])
        return cur, lin, fe

    def _native_fe_keys(self) -> set:
        """The native factors' keys that have a first estimate (FEJ; empty otherwise), with their values at
        the mixed point in ``self._native_fe`` (cached: first estimates change only with the structure)."""
        if not self.fej:
            return set()
        if self._native_fe is None:
            fe = [k for k in self._native_keys() if self.state.first_estimate_exists(k)]
            self._native_fe = (set(fe), self.state.gtsam_values(fe, mixed=True))
        return self._native_fe[0]

    def _native_layout(self) -> tuple:
        """(pose keys with their slots, other keys, (key, offset, dim) of the free other keys) of the native factors."""
        if self._native_lay is None:
            st = self.state
            offs, _ = self._free_offsets()
            keys = self._native_keys()
            poses = [(k, st.slot[k][1]) for k in keys if st.kind(k) == POSE]
            others = [k for k in keys if st.kind(k) != POSE]
            steps = [(k, offs[k], KIND_DIM[st.kind(k)]) for k in others if k in offs]
            self._native_lay = (poses, others, steps)
        return self._native_lay

    def _native_now(self) -> tuple[gtsam.Values, gtsam.Values]:
        """The native factors' values at the current estimate: (non-pose keys only, all keys)."""
        poses, others, _ = self._native_layout()
        rest = self._zero_values(others).retract(self._vector_values(others))
        full = gtsam.Values(rest)
        full.insert(self.state.gtsam_values([k for k, _ in poses]))
        return rest, full

    def _zero_values(self, keys) -> gtsam.Values:
        """A gtsam.Values holding zero (``Vector`` / ``ConstantBias``) at ``keys``, kept in sync across steps.

        ``zero.retract(v)`` is then the Values of the vectors/biases ``v``: both retractions add, and
        ``0 + x`` is ``x`` exactly; one C++ retract replaces key-by-key inserts (a ``ConstantBias``
        insert costs ~25 us in pybind's overload resolution)."""
        z, zk = self._zero, self._zero_kinds
        want = {k: self.state.kind(k) for k in keys}
        for k in [k for k, kind in zk.items() if want.get(k) != kind]:
            z.erase(k)
            del zk[k]
        for k, kind in want.items():
            if k not in zk:
                z.insert(k, to_gtsam(np.zeros(KIND_DIM[kind]), kind))
                zk[k] = kind
        return z

    def _vector_values(self, keys) -> gtsam.VectorValues:
        vv = gtsam.VectorValues()
        st = self.state
        for k in keys:
            kind, s = st.slot[k]
            vv.insert(k, st._arr[kind].value[s])
        return vv

    def _native_candidate(self, now: tuple, dx: np.ndarray, cand: dict) -> tuple[gtsam.Values, gtsam.Values]:
        """:meth:`_native_now` at the candidate ``cand`` = current (+) ``dx``, from the current ``now``.

        Velocities, points and biases retract by addition both here (``x + d``) and in GTSAM
        (``Values.retract``: ``Vector`` and ``ConstantBias`` add the same doubles), so their
        candidate values come from one ``retract`` in C++ instead of key-by-key inserts (a
        ``ConstantBias`` insert costs ~25 us in pybind's overload resolution); poses are set
        from the candidate arrays (GTSAM's Pose3 retraction is not our ``T Exp(d)`` to the bit), by
        ``update`` on a copy of the current values (half the cost of a Pose3 ``insert``).
        """
        poses, _, steps = self._native_layout()
        vv = gtsam.VectorValues()
        for k, off, d in steps:
            vv.insert(k, dx[off:off + d])
        rest = now[0].retract(vv)
        full = gtsam.Values(now[1])
        full.update(rest)
        arr = cand.get(POSE, self.state._arr[POSE].value)
        for k, s in poses:
            full.update(k, gtsam.Pose3(arr[s]))
        return rest, full

    def _linearize_native(self, factor, keys, cur: gtsam.Values | None = None, lin_vals: gtsam.Values | None = None,
                          at_cur: bool = False):
        """Whitened error at ``cur`` and Jacobian blocks at the mixed point; ``cur`` / ``lin_vals`` may hold more keys.

        ``at_cur``: the mixed point of this factor's keys is ``cur`` (no key has a first estimate); then
        with a Gaussian noise model the whitened error is ``-b`` of the same linearization (GTSAM whitens
        ``b = -h(x)`` with the same operations as ``whitenedError``; checked bitwise on the VINS factors)."""
        if cur is None:
            cur = self.state.gtsam_values(keys)
            lin_vals = self.state.gtsam_values(keys, mixed=True) if self.fej else cur
        e, A = self._native_jacobian(factor, cur, lin_vals, at_cur)
        return e, self._native_split(factor, keys, A)

    def _native_jacobian(self, factor, cur: gtsam.Values, lin_vals: gtsam.Values, at_cur: bool, model=None):
        """Whitened error at ``cur`` and the whole whitened Jacobian (its keys' blocks side by side) at the
        mixed point ``lin_vals``: see :meth:`_linearize_native`. ``model``: ``factor.noiseModel()`` if known."""
        model = factor.noiseModel() if model is None else model
        if at_cur and not isinstance(model, (gtsam.noiseModel.Robust, gtsam.noiseModel.Constrained)):
            A, b = factor.linearize(cur).jacobian()
            return -np.asarray(b, dtype=float).ravel(), A
        e = np.asarray(factor.whitenedError(cur), dtype=float).ravel()
        A, _ = factor.linearize(lin_vals).jacobian()
        if self.fej and isinstance(model, gtsam.noiseModel.Robust):
            # whitenedError and linearize carry sqrt(w) of the residual at their own values; IRLS with FEJ
            # takes the weight at the current estimate for the mixed-point Jacobian too (fejgraph.robust)
            w_cur, w_lin = (model.robust().weight(float(np.linalg.norm(model.noise().whiten(factor.unwhitenedError(v)))))
                            for v in (cur, lin_vals))
            A = A * np.sqrt(w_cur / w_lin) if w_lin > 0 else A
        return e, A

    def _native_split(self, factor, keys, A: np.ndarray) -> list[np.ndarray]:
        """A native factor's Jacobian ``A`` split into its keys' column blocks (cuts cached per factor)."""
        hit = self._native_cuts.get(id(factor))
        if hit is None or hit[0] is not factor:
            dims = [KIND_DIM[self.state.kind(k)] for k in keys]
            hit = self._native_cuts[id(factor)] = (factor, np.cumsum([0] + dims).tolist())
        cuts = hit[1]
        return [A[:, cuts[i]:cuts[i + 1]] for i in range(len(keys))]

    def _cost(self, cand: dict | None = None, native: tuple | None = None) -> float:
        """Total cost sum ||e_w||^2 at the current values, or at a candidate; inf if geometry is invalid.

        ``native``: the native factors' values at that point (:meth:`_native_now` / :meth:`_native_candidate`).
        The priors' errors are left in ``self._cost_prior_errors`` (``None`` if not all were computed) for
        the linearization at that point (:meth:`optimize`)."""
        total = 0.0
        self._cost_prior_errors = None
        for grp in self.groups.values():
            if not len(grp):
                continue
            c = grp.checked_cost(self.state, None if cand is None else self._gather_candidate(grp, cand))
            if c == np.inf:
                return np.inf
            total += c
        if self.native:
            if native is not None:
                vals = native[1]
            else:
                keys = self._native_keys()
                vals = self.state.gtsam_values(keys) if cand is None else self._candidate_values(keys, cand)
            for factor, _ in self.native:
                total += 2.0 * float(factor.error(vals))  # ||e_w||^2, or 2 rho(||e_w||) for a robust noise model
        errors = []
        for prior in self.priors:
            e = self._prior_error(self._prior_layout(prior), cand)
            errors.append(e)
            total += float(e @ e)
        self._cost_prior_errors = errors
        return total

    # candidate values: per kind, a full copy of the value array with the step applied
    def _candidate(self, dx: np.ndarray) -> dict:
        if self._kind_steps is None:
            self._kind_steps = self._candidate_layout()
        cand = {}
        for kind, (slots, idx) in self._kind_steps.items():
            arr = self.state._arr[kind].value.copy()
            step = dx[idx]
            # state.retract, with the compiled Exp for poses (a few per candidate: numpy's overhead dominated)
            arr[slots] = arr[slots] @ se3_exp_batch(step) if kind == POSE else retract(kind, arr[slots], step)
            cand[kind] = arr
        return cand

    def _candidate_layout(self) -> dict:
        """Per kind with free keys: their slots and, row by row, their columns of the step ``dx`` (free keys
        in column-offset order, the order of :meth:`_free_offsets`)."""
        offs, _ = self._free_offsets()
        slot = self.state.slot
        kinds = [slot[k][0] for k in offs]
        slots = np.fromiter((slot[k][1] for k in offs), np.int64, count=len(offs))
        off = np.fromiter(offs.values(), np.int64, count=len(offs))
        out = {}
        for kind in dict.fromkeys(kinds):
            sel = np.fromiter((kd == kind for kd in kinds), bool, count=len(kinds))
            out[kind] = (slots[sel], off[sel][:, None] + np.arange(KIND_DIM[kind])[None, :])
        return out

    def _gather_candidate(self, grp: FactorGroup, cand: dict) -> tuple:
        sl = grp.slots(self.state)
        out = []
        for j, kind in enumerate(grp.kernel.key_types):
            src = cand.get(kind, self.state._arr[kind].value)
            out.append(src[sl[:, j]])
        return tuple(out)

    def _candidate_value(self, key: int, cand: dict) -> np.ndarray:
        kind, s = self.state.slot[key]
        return cand.get(kind, self.state._arr[kind].value)[s]

    def _candidate_values(self, keys, cand) -> gtsam.Values:
        v = gtsam.Values()
        for k in keys:
            v.insert(k, to_gtsam(self._candidate_value(k, cand), self.state.kind(k)))
        return v

    # ------------------------------------------------------------------ optimization
    def optimize(self) -> OptimizeResult:
        """Levenberg-Marquardt to convergence. Raises :class:`UnderconstrainedError` (state unchanged) if singular."""
        t0 = time.perf_counter()
        p = self.params
        snap = self.state.snapshot()
        try:
            nv = self._native_now() if self.native else None  # native factors' values at the current estimate
            cost0 = cost = self._cost() if nv is None else self._cost(native=nv)
            pe = self._cost_prior_errors  # the priors' errors at the current estimate
            lam, it = p.lambda_initial, 0
            for it in range(1, p.max_iterations + 1):
                sysm = self._linearize(nv, pe)
                if sysm.n_r + sysm.n_e == 0:
                    break
                accepted = False
                while lam <= p.lambda_max:
                    try:
                        dx = sysm.factorize(lam).solve()
                    except NotPositiveDefinite:
                        lam *= p.lambda_factor
                        continue
                    if not np.all(np.isfinite(dx)):
                        lam *= p.lambda_factor
                        continue
                    cand = self._candidate(dx)
                    cnv = None if nv is None else self._native_candidate(nv, dx, cand)
                    new_cost = self._cost(cand) if cnv is None else self._cost(cand, native=cnv)
                    if new_cost <= cost:
                        for kind, arr in cand.items():
                            self.state._arr[kind].value[:] = arr
                        nv, pe = cnv, self._cost_prior_errors
                        accepted = True
                        lam = max(lam / p.lambda_factor, 1e-12)
                        break
                    lam *= p.lambda_factor
                if not accepted:
                    break
                decrease = cost - new_cost
                cost = new_cost
                if decrease <= p.relative_tol * max(cost, 1e-300) or decrease <= p.absolute_tol:
                    break
            self._cov_cache = None
            c = self.marginal_constant  # reported errors include what marginalization left unexplained
            return OptimizeResult(it, cost0 + c, cost + c, (time.perf_counter() - t0) * 1e3)
        except BaseException:
            self.state.restore(snap)
            self._changed()
            raise

    # ------------------------------------------------------------------ covariance
    def _information(self):
        """Factorization of the undamped information matrix at the current estimate (cached)."""
        if self._cov_cache is None:
            sysm = self._linearize()
            try:
                red = sysm.factorize(0.0)
            except NotPositiveDefinite as exc:
                keys = self._weakest_keys(sysm)
                names = ", ".join(key_name(k) for k in keys)
                raise UnderconstrainedError(f"information matrix is singular ({exc}); the weakest direction "
                                            f"involves {names} (gauge not fixed, or a variable unobserved)", keys) from exc
            self._cov_cache = red
        return self._cov_cache

    def _weakest_keys(self, sysm: BlockSystem, top: int = 4) -> tuple[int, ...]:
        """Keys with the largest components in the weakest eigenvector of the reduced information."""
        offs, _ = self._free_offsets()
        inv = {}
        for k, o in offs.items():
            for i in range(KIND_DIM[self.state.kind(k)]):
                inv[o + i] = k
        d3 = np.arange(3)
        weak_lm = [int(e) for e in np.nonzero(np.linalg.eigvalsh(sysm.C).min(axis=1) <= 1e-12 * max(1.0, float(np.abs(sysm.C).max())))[0]] \
            if sysm.n_e else []
        if weak_lm:
            return tuple(inv[sysm.n_r + 3 * e] for e in weak_lm[:top])
        del d3
        w, V = np.linalg.eigh(sysm.S) if sysm.n_r else (np.zeros(0), np.zeros((0, 0)))
        if not len(w):
            return ()
        v = np.abs(V[:, 0])
        out: list[int] = []
        for i in np.argsort(-v):
            k = inv[int(i)]
            if k not in out:
                out.append(k)
            if len(out) >= top:
                break
        return tuple(out)

    def covariance(self, key: int) -> np.ndarray:
        """Marginal covariance of ``key`` in its chart at the estimate (Pose3: [rot, trans])."""
        offs, dim = self._free_offsets()
        if key not in offs:
            raise UnknownKeyError(f"key {key_name(key)} is not a free variable of the smoother")
        d = KIND_DIM[self.state.kind(key)]
        red = self._information()
        off = offs[key]
        if off < red.system.n_r:
            cols = off + np.arange(d)
            C = red.reduced_inverse_columns(cols)[cols]
        else:
            C = red.landmark_covariance((off - red.system.n_r) // 3)
        return 0.5 * (C + C.T)

    # ------------------------------------------------------------------ marginalization
    def factors_touching(self, keys) -> dict:
        """Masks/indices of the factors that touch any of ``keys``."""
        ks = np.fromiter(keys, np.int64) if not isinstance(keys, np.ndarray) else keys
        out = {"groups": {gid: np.isin(g.keys, ks).any(axis=1) for gid, g in self.groups.items()}}
        kset = set(int(k) for k in ks)
        out["native"] = [i for i, (_, fk) in enumerate(self.native) if kset.intersection(fk)]
        out["priors"] = [i for i, p in enumerate(self.priors) if kset.intersection(p.keys)]
        return out

    def marginalize(self, keys_M) -> MarginalizationResult:
        """Marginalize ``keys_M`` into a prior on their Markov blanket (see the module docstring).

        Atomic: if it raises (e.g. :class:`UnderconstrainedError` naming the keys of ``x_M``), the
        smoother is left exactly as before the call (values, first estimates, frozen set,
        factors, priors, marginalized keys); see :meth:`transaction`.
        """
        with self.transaction():
            return self._marginalize(keys_M)

    # ------------------------------------------------------------------ transactions
    def snapshot(self) -> dict:
        """A deep copy of everything an update may change (state, factor groups, native factors, priors)."""
        groups = {gid: FactorGroup(g.kernel, g.keys.copy(), {k: v.copy() for k, v in g.meas.items()},
                                   g.sqrt_info.copy(), robust=g.robust) for gid, g in self.groups.items()}
        return {"state": self.state.snapshot(), "groups": groups, "native": list(self.native),
                "priors": list(self.priors), "marginalized": set(self.marginalized),
                "marginal_constant": self.marginal_constant}

    def restore(self, snap: dict) -> None:
        """Put back a :meth:`snapshot` (the snapshot stays usable)."""
        self.state.restore(snap["state"])
        self.groups = {gid: FactorGroup(g.kernel, g.keys.copy(), {k: v.copy() for k, v in g.meas.items()},
                                        g.sqrt_info.copy(), robust=g.robust) for gid, g in snap["groups"].items()}
        self.native, self.priors = list(snap["native"]), list(snap["priors"])
        self.marginalized = set(snap["marginalized"])
        self.marginal_constant = snap["marginal_constant"]
        self._changed()

    @contextlib.contextmanager
    def transaction(self):
        """``with smoother.transaction(): ...``: on any exception inside, restore the state from before and re-raise.

        Use it around a whole update (insert, add_factors, optimize, marginalize) so that a failing
        step can be dropped and the caller go on from where it was.
        """
        snap = self.snapshot()
        try:
            yield self
        except BaseException:
            self.restore(snap)
            raise

    def _marginalize(self, keys_M) -> MarginalizationResult:
        t0 = time.perf_counter()
        keys_M = [int(k) for k in keys_M]
        for k in keys_M:
            if k not in self.state:
                raise UnknownKeyError(f"cannot marginalize key {key_name(k)}: it has no value in the smoother")
        if self.monitor is not None:
            self.monitor.before(self)
        touch = self.factors_touching(keys_M)
        mset = set(keys_M)
        keys_R: list[int] = []
        seen = set(mset)

        def _collect(ks):
            for k in ks:
                k = int(k)
                if k not in seen:
                    seen.add(k)
                    keys_R.append(k)

        for gid, mask in touch["groups"].items():
            if mask.any():
                _collect(np.unique(self.groups[gid].keys[mask]))
        for i in touch["native"]:
            _collect(self.native[i][1])
        for i in touch["priors"]:
            _collect(self.priors[i].keys)

        new_fe = []
        if self.fej:
            for k in keys_R:
                if self.state.kind(k) in FEJ_KINDS and self.state.record_first_estimate(k):
                    new_fe.append(k)

        frozen = self.state.frozen
        cols_M = [k for k in keys_M if k not in frozen]
        cols_R = [k for k in keys_R if k not in frozen]
        order = cols_M + cols_R
        offs, d = {}, 0
        for k in order:
            offs[k] = d
            d += KIND_DIM[self.state.kind(k)]
        dM = sum(KIND_DIM[self.state.kind(k)] for k in cols_M)
        rows_J, rows_e = [], []

        def _place(keys_arr, e, H):
            J = np.zeros((e.shape[0], e.shape[1], d))
            for a, Ha in enumerate(H):
                for n, k in enumerate(keys_arr[:, a]):
                    o = offs.get(int(k))
                    if o is not None:
                        J[n, :, o:o + Ha.shape[2]] = Ha[n]
            rows_J.append(J.reshape(-1, d))
            rows_e.append(e.reshape(-1))

        for gid, mask in touch["groups"].items():
            if mask.any():
                sub = self.groups[gid].select(mask)
                e, H = sub.evaluate(self.state, self.fej)
                _place(sub.keys, e, H)
        for i in touch["native"]:
            factor, fk = self.native[i]
            e, H = self._linearize_native(factor, fk)
            _place(np.asarray([fk]), e[None], [h[None] for h in H])
        for i in touch["priors"]:
            pr = self.priors[i]
            e = prior_error(pr, self.state)
            J = np.zeros((len(e), d))
            for k, sl in zip(pr.keys, pr.column_slices()):
                if k in offs:
                    J[:, offs[k]:offs[k] + (sl.stop - sl.start)] = pr.A[:, sl]
            rows_J.append(J)
            rows_e.append(e)

        J = np.vstack(rows_J) if rows_J else np.zeros((0, d))
        e = np.concatenate(rows_e) if rows_e else np.zeros(0)
        prior = None
        if self.variant is Variant.FIXED:
            frozen.update(keys_R)
        elif cols_R:
            A_p, b_p, const = eliminate(J[:, :dM], J[:, dM:], e, cols_M, return_constant=True)
            self.marginal_constant += const
            if len(b_p):
                prior = LinearPrior(tuple(cols_R), tuple(KIND_DIM[self.state.kind(k)] for k in cols_R), A_p, b_p,
                                    {k: self.state.value(k) for k in cols_R})
        elif dM:
            eliminate(J[:, :dM], J[:, dM:], e, cols_M)  # still reject under-constrained x_M

        # drop marginalized factors and states
        for gid, mask in touch["groups"].items():
            if mask.any():
                self.groups[gid].keep(~mask)
        drop_n = set(touch["native"])
        self.native = [f for i, f in enumerate(self.native) if i not in drop_n]
        drop_p = set(touch["priors"])
        self.priors = [p for i, p in enumerate(self.priors) if i not in drop_p]
        self.state.remove(keys_M)
        self.marginalized.update(keys_M)
        for g in self.groups.values():
            g._slots = None
        if prior is not None:
            self.priors.append(prior)
        self._changed()
        return MarginalizationResult(tuple(keys_M), tuple(keys_R), tuple(new_fe),
                                     0 if prior is None else len(prior.b), (time.perf_counter() - t0) * 1e3)

    def remove_factors(self, predicate_keys) -> int:
        """Drop (without marginalizing) every kernel factor for which ``predicate_keys(keys (N, k)) -> mask`` is True."""
        n = 0
        for g in self.groups.values():
            m = predicate_keys(g.keys)
            n += int(m.sum())
            g.keep(~m)
        self._changed()
        return n

    def neighbors(self, keys) -> set[int]:
        """Keys sharing a factor with any of ``keys`` (themselves excluded)."""
        touch = self.factors_touching(list(keys))
        out: set[int] = set()
        for gid, mask in touch["groups"].items():
            if mask.any():
                out.update(int(k) for k in np.unique(self.groups[gid].keys[mask]))
        for i in touch["native"]:
            out.update(self.native[i][1])
        for i in touch["priors"]:
            out.update(self.priors[i].keys)
        return out - set(int(k) for k in keys)
