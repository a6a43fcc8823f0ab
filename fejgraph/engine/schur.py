"""The window's FEJ system with its point keys eliminated by a Schur complement (the classic BA reduction).

For windows with many 3-dimensional keys that no factor shares (landmarks in visual odometry),
GTSAM's multifrontal elimination from Python costs far more than the reduction done in blocks.
The system is the one :mod:`fejgraph.engine.linearize` builds (FEJ: every Jacobian at the mixed
point ``x_bar``, every residual at ``x``); only the solve differs.

- *Eliminated* keys ``E``: 3-dimensional, not frozen, every factor on them in Jacobian form
  (a ``NoiseModelFactor`` without a constrained model, not a marginal prior) and no factor on
  two of them, so their information ``C`` is block-diagonal. Their factors (the *E-factors*) are
  linearized by GTSAM (``NonlinearFactorGraph.linearize``, C++) and read as blocks from one
  ``sparseJacobian_`` per graph: ``A`` at ``x_bar``, ``b`` at ``x``.
- *Reduced* keys ``R``: all others; the factors on ``R`` only give the dense ``(H_RR, g_R)``
  (:func:`~fejgraph.engine.dense.fej_normal_equations`).

A Levenberg-Marquardt trial adds GTSAM's damping ``lambda I`` (or ``lambda max(diag(H), floor)``,
GTSAM's ``diagonalDamping``) and solves, in
:class:`fejgraph.solve.BlockSystem`'s compiled loops,
``(S - W C^-1 W^T) dx_R = g_R - W C^-1 g_E``, ``dx_E = C^-1 (g_E - W^T dx_R)``
(``S``, ``W``, ``C``: the blocks of ``H = A^T A`` over ``R x R``, ``R x E``, ``E x E``; ``g = A^T b``).
"""
from __future__ import annotations

from collections import deque
from itertools import chain

import gtsam
import numpy as np

from fejgraph.engine.camera_batch import CameraBatches
from fejgraph.engine.slot_table import SlotTable, slot_table
from fejgraph.engine.dense import KeyLayout, fej_normal_equations
from fejgraph.engine.linearize import mixed_point
from fejgraph.errors import UnderconstrainedError
from fejgraph.solve import BlockSystem, NotPositiveDefinite

__all__ = ["SchurLayout", "SchurSystem", "schur_layout", "SCHUR_MIN_POINTS", "SCHUR_MAX_REDUCED"]

#: the Schur path is taken with at least this many eliminated keys ...
SCHUR_MIN_POINTS = 16
#: ... and at most this many reduced dimensions (the reduced system is factored densely)
SCHUR_MAX_REDUCED = 900


def eliminable_keys(core, table: SlotTable | None = None) -> list[int]:
    """The keys ``E`` (module docstring), in the window's key order."""
    table = slot_table(core, batch=False) if table is None else table
    n = len(core.factors)
    frozen, slots_of, slot_keys = core.frozen, core.key_slots, core.slot_keys
    active = table.active[:n]
    bad = np.flatnonzero(active & ~table.ok_e[:n]).tolist()
    bad_keys = {k for i in bad for k in slot_keys[i]}
    cand = {k for k, d in core.dims.items() if d == 3 and k not in frozen and slots_of[k] and k not in bad_keys}
    # no factor on two eliminated keys: only factors on two or more three-dimensional keys are checked
    shared = set()
    for i in np.flatnonzero(active & (table.n_points[:n] > 1)).tolist():
        ks = slot_keys[i]
        if sum(map(cand.__contains__, ks)) > 1:
            shared.update(ks)
    cand -= shared
    return [k for k in core.dims if k in cand]


class _Offsets:
    """``offset_of`` for arrays of keys: each key's column in the block system (``-1``: none)."""

    def __init__(self, keys, offsets):
        keys = np.asarray(keys, np.uint64)
        order = np.argsort(keys, kind="stable")
        self.keys, self.offsets = keys[order], np.asarray(offsets, np.int64)[order]

    def __call__(self, keys: np.ndarray) -> np.ndarray:
        keys = np.asarray(keys, np.uint64)
        if not len(self.keys):
            return np.full(keys.shape, -1, np.int64)
        pos = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        return np.where(self.keys[pos] == keys, self.offsets[pos], -1)


class _BlockReader:
    """Reads the whitened ``A`` blocks and ``b`` of a fixed list of E-factors from ``sparseJacobian_``.

    Factors are grouped by shape (rows, key dimensions); within a factor the reduced keys come
    first in the factor's own order, the eliminated key last (the compiled pose-point path of
    :class:`~fejgraph.solve.BlockSystem` takes ``[6, 3]``). Each group's Jacobians are one array
    ``(N, m, D)`` (the key blocks side by side), filled by one scatter: an entry ``(i, j, s)`` of
    ``sparseJacobian_`` (GTSAM leaves exact zeros out, so the entries can change between calls)
    lands at ``row_base[i] + key_start[factor(i), key(j)] + col_in[j]``.
    """

    def __init__(self, factors, keys_of, e_index: dict, offsets_of, dims: dict):
        self.graph = gtsam.NonlinearFactorGraph()
        for f in factors:
            self.graph.push_back(f)
        nf = len(factors)
        nk = np.fromiter(map(len, keys_of), np.int64, nf)
        flat = np.fromiter(chain.from_iterable(keys_of), np.uint64, int(nk.sum()))
        keys, kinv = np.unique(flat, return_inverse=True)            # the graph's keys, sorted (GTSAM's columns)
        kdim = np.fromiter(map(dims.__getitem__, keys.tolist()), np.int64, len(keys))
        col_start = np.concatenate([[0], np.cumsum(kdim)])
        self.n_cols = int(col_start[-1])
        self.n_keys = len(keys)
        self.col_key = np.repeat(np.arange(len(keys)), kdim)
        self.col_in = np.arange(self.n_cols) - col_start[self.col_key]
        rows = np.fromiter((f.dim() for f in factors), np.int64, nf)
        row_start = np.concatenate([[0], np.cumsum(rows)])
        self.n_rows = int(row_start[-1])
        row_fac = np.repeat(np.arange(nf), rows)
        # within a factor its reduced keys first (in the factor's order), the eliminated one last
        fac = np.repeat(np.arange(nf), nk)
        is_e = np.fromiter(map(e_index.__contains__, flat.tolist()), bool, len(flat))
        order = np.lexsort((is_e, fac))
        ent_key = kinv.ravel()[order]                                    # index into keys, per ordered entry
        ent_start = np.concatenate([[0], np.cumsum(nk)[:-1]])
        pos = np.arange(len(flat)) - np.repeat(ent_start, nk)
        sig = np.full((nf, 2 + int(nk.max(initial=0))), -1, np.int64)   # (rows, key count, key dims...)
        sig[:, 0], sig[:, 1] = rows, nk
        sig[fac, 2 + pos] = kdim[ent_key]
        _, first, ginv = np.unique(sig, axis=0, return_index=True, return_inverse=True)
        ginv = ginv.ravel()
        ent_off = offsets_of(keys[ent_key])
        self.row_base = np.empty(self.n_rows, np.int64)
        codes, starts = [], []
        self.groups, base = [], 0
        for g in np.argsort(first).tolist():              # groups in order of first appearance
            members = np.flatnonzero(ginv == g)
            n0 = int(members[0])
            m, k = int(rows[n0]), int(nk[n0])
            kd = tuple(int(d) for d in sig[n0, 2:2 + k])
            D, N = sum(kd), len(members)
            rs = (row_start[members][:, None] + np.arange(m)).ravel()
            self.row_base[rs] = base + np.arange(N * m) * D
            ent = ent_start[members][:, None] + np.arange(k)
            codes.append((members[:, None] * self.n_keys + ent_key[ent]).ravel())
            starts.append(np.tile(np.concatenate([[0], np.cumsum(kd)[:-1]]), N))
            self.groups.append((m, kd, N, base, ent_off[ent], rs))
            base += N * m * D
        self.size = base
        codes = np.concatenate(codes) if codes else np.zeros(0, np.int64)
        starts = np.concatenate(starts) if starts else np.zeros(0, np.int64)
        order = np.argsort(codes)
        self.codes = codes[order]
        self.key_start = starts.astype(np.int64)[order]
        self.row_fac_code = row_fac * self.n_keys
        self._cache = None

    def _dest(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        c = self._cache
        if c is not None and len(c[0]) == len(i) and np.array_equal(c[0], i) and np.array_equal(c[1], j):
            return c[2]
        pos = np.searchsorted(self.codes, self.row_fac_code[i] + self.col_key[j])
        dest = self.row_base[i] + self.key_start[pos] + self.col_in[j]
        self._cache = (i, j, dest)
        return dest

    def blocks(self, lin_A: gtsam.GaussianFactorGraph, lin_b: gtsam.GaussianFactorGraph):
        """Per group: ``(offsets, e, [A_a])`` with ``e = -b`` (whitened residual), ``A`` from ``lin_A``."""
        S = lin_A.sparseJacobian_()
        i, j = S[0].astype(np.int64) - 1, S[1].astype(np.int64) - 1
        a_ent = j < self.n_cols
        flat = np.zeros(self.size)
        flat[self._dest(i[a_ent], j[a_ent])] = S[2][a_ent]
        if lin_b is not lin_A:
            S = lin_b.sparseJacobian_()
            i, j = S[0].astype(np.int64) - 1, S[1].astype(np.int64) - 1
        bb = j == self.n_cols
        b = np.zeros(self.n_rows)
        b[i[bb]] = S[2][bb]
        out = []
        for m, kd, N, base, offs, rs in self.groups:
            J = flat[base:base + N * m * sum(kd)].reshape(N, m, sum(kd))
            Hs, o = [], 0
            for d in kd:
                Hs.append(J[:, :, o:o + d])
                o += d
            out.append((offs, -b[rs].reshape(N, m), Hs))
        return out


class SchurLayout:
    """What stays fixed while the window's structure does (one per ``Smoother.version``)."""

    def __init__(self, core, version: int, e_keys: list[int], batch: bool = True):
        self.version = version
        self.e_keys = e_keys
        e_index = dict(zip(e_keys, range(len(e_keys))))
        self.e_index = e_index
        self.r_all = [k for k in core.dims if k not in e_index and core.key_slots[k]]
        self.r_free = [k for k in self.r_all if k not in core.frozen]
        self.r_offset, o = {}, 0
        for k in self.r_free:
            self.r_offset[k] = o
            o += core.dims[k]
        self.n_r, self.n_e = o, len(e_keys)
        self.dims = core.dims
        self.r_layout = KeyLayout(self.r_all, core.dims)
        keep = np.ones(self.r_layout.n, bool)
        for k, j, d in zip(self.r_layout.keys, self.r_layout.offsets, self.r_layout.dims_list):
            if k in core.frozen:
                keep[j:j + d] = False
        self.r_keep = None if keep.all() else np.nonzero(keep)[0]
        self.offsets_of = _Offsets(e_keys + self.r_free,
                                   np.concatenate([self.n_r + 3 * np.arange(self.n_e, dtype=np.int64),
                                                   np.fromiter(self.r_offset.values(), np.int64, len(self.r_free))]))
        table = slot_table(core, batch)
        n = len(core.factors)
        in_batch = (table.sig[:n] >= 0) if batch else np.zeros(n, bool)
        batched = np.flatnonzero(in_batch)
        self.batches = CameraBatches(core, table, batched, self.offsets_of) if len(batched) else None
        # the factors that are not batched, in slot order: on an eliminated key (read in blocks) or not
        others = np.flatnonzero(table.active[:n] & ~in_batch).tolist()
        slot_keys, fe_slots = core.slot_keys, core.fe_slots
        on_e = [any(map(e_index.__contains__, slot_keys[i])) for i in others]
        self.free_e = self._reader(core, [i for i, t in zip(others, on_e) if t and i not in fe_slots])
        self.fe_e = self._reader(core, [i for i, t in zip(others, on_e) if t and i in fe_slots])
        parts = {id(g): gtsam.NonlinearFactorGraph() for g in (core._free_g, core._fe_j, core._fe_h)}
        for i, t in zip(others, on_e):
            if not t:
                parts[id(core._graph_of(i))].push_back(core.factors[i])
        self.r_parts = tuple(parts[id(g)] for g in (core._free_g, core._fe_j, core._fe_h))
        self.rest = None
        if self.batches is not None:                # every factor that is not batched, for the error
            self.rest = gtsam.NonlinearFactorGraph()
            for i in others:
                self.rest.push_back(core.factors[i])
        self.coupling_cache: dict = {}

    def offset_of(self, key: int) -> int:
        """``key``'s column in the block system: reduced, ``n_r + 3 e`` for eliminated key ``e``, ``-1`` frozen."""
        e = self.e_index.get(key)
        if e is not None:
            return self.n_r + 3 * e
        return self.r_offset.get(key, -1)

    def error(self, values: gtsam.Values) -> float | None:
        """GTSAM's nonlinear error at ``values`` with the batched factors evaluated in bulk (``None``: no batch)."""
        if self.batches is None:
            return None
        return float(self.rest.error(values)) + self.batches.error(values)

    def _reader(self, core, slots):
        if not slots:
            return None
        return _BlockReader([core.factors[i] for i in slots], [core.slot_keys[i] for i in slots], self.e_index,
                            self.offsets_of, core.dims)


def schur_layout(core, batch: bool = True) -> SchurLayout | None:
    """The window's :class:`SchurLayout` if the Schur path applies (enough eliminated keys, a small
    enough reduced system), else ``None``."""
    e = eliminable_keys(core, slot_table(core, batch=False))
    if len(e) < SCHUR_MIN_POINTS:
        return None
    n_r = sum(d for k, d in core.dims.items() if k not in core.frozen) - 3 * len(e)
    if n_r > SCHUR_MAX_REDUCED:
        return None
    return SchurLayout(core, core.version, e, batch)


class SchurSystem:
    """The FEJ system at one estimate with ``E`` reduced out; ``solve(lam)`` gives a ``VectorValues`` step."""

    def __init__(self, layout: SchurLayout, values: gtsam.Values, first: gtsam.Values, fallback,
                 min_diagonal: float | None = None):
        self.layout = lay = layout
        self.min_diagonal = min_diagonal     # diagonal damping (LMSettings.diagonal_damping), else lambda I
        self.fallback = fallback           # () -> a GraphSystem, for a trial the blocks cannot factor
        self._graph_system = None
        free_r, fe_r, fe_h = lay.r_parts
        H, g = fej_normal_equations(free_r, fe_r, fe_h, values, first, lay.r_layout)
        if lay.r_keep is not None:
            H, g = H[np.ix_(lay.r_keep, lay.r_keep)], g[lay.r_keep]
        sysm = BlockSystem(lay.n_r, lay.n_e)
        sysm.S = H
        sysm.g_r = -g                       # BlockSystem: g = J^T e, e = -b
        if lay.free_e is not None:
            lin = lay.free_e.graph.linearize(values)
            for offs, e, Hs in lay.free_e.blocks(lin, lin):
                sysm.add_blocks(offs, e, Hs)
        if lay.fe_e is not None:
            mixed = mixed_point(values, first)
            for offs, e, Hs in lay.fe_e.blocks(lay.fe_e.graph.linearize(mixed), lay.fe_e.graph.linearize(values)):
                sysm.add_blocks(offs, e, Hs)
        if lay.batches is not None:
            for offs, e, Hs in lay.batches.blocks(values, first if first.size() else None):
                sysm.add_blocks(offs, e, Hs)
        sysm.finalize(lay.coupling_cache)
        self.system = sysm

    def solve(self, lam: float) -> gtsam.VectorValues:
        lay = self.layout
        try:
            if self.min_diagonal is None:
                dx = self.system.factorize(lam, identity=True).solve()
            else:
                dx = self.system.factorize(lam, floor=self.min_diagonal).solve()
        except NotPositiveDefinite:
            if self._graph_system is None:
                self._graph_system = self.fallback()
            return self._graph_system.solve(lam)     # GTSAM's elimination: its error names the key
        if not np.all(np.isfinite(dx)):
            raise UnderconstrainedError("the Schur-reduced system gave a non-finite step", ())
        out = gtsam.VectorValues()
        dims = lay.dims
        for k in lay.r_all:
            o = lay.r_offset.get(k)
            out.insert(k, np.zeros(dims[k]) if o is None else dx[o:o + dims[k]])
        if lay.n_e:       # one insert per landmark, its row of the step (a view), looped in C
            deque(map(out.insert, lay.e_keys, dx[lay.n_r:].reshape(-1, 3)), maxlen=0)
        return out
