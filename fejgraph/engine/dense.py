"""The window's FEJ normal equations as one dense matrix, for windows small enough to solve densely.

For a window of ``n`` tangent dimensions up to :data:`DENSE_MAX_DIM`, building and factoring the
dense ``n x n`` system in C++/LAPACK is cheaper than GTSAM's multifrontal elimination from Python
(which costs about 100 us per solve even for a 6-pose Pose2 window, against 19 us for its own
``optimizeDensely``). The system is the same as :mod:`fejgraph.engine.linearize` builds:

- ``H = sum_f A_f(x_bar)^T A_f(x_bar)``, ``g = sum_f A_f(x_bar)^T b_f(x)`` (GTSAM's whitened
  ``A``, ``b = -e``), from one ``augmentedHessian`` of the linearized factors (free factors at
  ``x``, first-estimate factors at ``x_bar``) plus the linear-term correction
  ``A_m^T (b_c - b_m)`` of the first-estimate factors;
- a Levenberg-Marquardt trial solves ``(H + lambda I) dx = g`` (diagonal damping:
  ``(H + lambda max(diag(H), floor)) dx = g``) by Cholesky (LAPACK ``dpotrf``);
  a failed factorization (not positive definite) names the key at the failing pivot.
Frozen keys (FIXED) are left out of the solve: ``dx_k = 0``.
"""
from __future__ import annotations

import gtsam
import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from fejgraph.engine.linearize import hessian_correction, mixed_point
from fejgraph.errors import UnderconstrainedError, key_name

__all__ = ["DenseSystem", "DENSE_MAX_DIM", "DENSE_NO_SCHUR_MAX_DIM"]

#: windows up to this many tangent dimensions are solved densely
DENSE_MAX_DIM = 240
#: and up to this many where the landmark Schur path does not apply (engine.schur)
DENSE_NO_SCHUR_MAX_DIM = 300


def _offsets(dims_list) -> list:
    out, o = [], 0
    for d in dims_list:
        out.append(o)
        o += d
    return out


class _Columns:
    """An ordering over the keys of one linear graph and where its columns sit in the system."""

    def __init__(self, graph_keys, layout: "DenseLayout"):
        present = set(graph_keys)
        self.ordering = gtsam.Ordering()
        pos = []
        for t, k in enumerate(layout.keys):
            if k in present:
                self.ordering.push_back(k)
                pos.append(t)
        self.full = len(pos) == len(layout.keys)
        self.cols = np.arange(layout.n) if self.full else (
            np.concatenate([_key_cols(layout, t) for t in pos]) if pos else np.zeros(0, np.int64))
        self.grid = np.ix_(self.cols, self.cols)


def _columns_of(lay) -> None:
    """Offsets, size and key positions of a layout with ``keys``/``dims_list``."""
    lay.offsets = _offsets(lay.dims_list)
    lay.n = lay.offsets[-1] + lay.dims_list[-1] if lay.keys else 0
    lay.pos = {k: t for t, k in enumerate(lay.keys)}


def _key_cols(lay, t: int) -> np.ndarray:
    """The system columns of the ``t``-th key of a layout."""
    j = lay.offsets[t]
    return np.arange(j, j + lay.dims_list[t])


_FULL = object()       # the linear graph holds every key of the layout
_IDENTITY = object()   # the first-estimate factors' columns are the layout's


class DenseLayout:
    """What stays fixed while the window's structure does (one per ``Smoother.version``): the key
    order and offsets, the system's ordering, and the first-estimate factors in Jacobian form (``fe``:
    the window's graph of them in slot layout, holes included)."""

    def __init__(self, core, version: int):
        self.version = version
        self.keys = [k for k in core.dims if core.key_slots[k]]
        self.dims = core.dims
        self.dims_list = [core.dims[k] for k in self.keys]
        _columns_of(self)
        self.slices = [(k, slice(j, j + d)) for k, j, d in zip(self.keys, self.offsets, self.dims_list)]
        self.frozen = set(core.frozen)
        self.fe = core._fe_j
        self.has_fe = bool(self.fe.nrFactors())
        self.fe_map = None          # _assemble's caches (first use)
        self.lin_cols = None
        self.free = None
        if self.frozen:
            keep = np.ones(self.n, bool)
            for k, j, d in zip(self.keys, self.offsets, self.dims_list):
                if k in self.frozen:
                    keep[j:j + d] = False
            self.free = np.nonzero(keep)[0]


class DenseSystem:
    """The dense FEJ system of a window at one estimate; ``solve(lam)`` gives a ``VectorValues`` step.

    ``H, g`` from one ``augmentedHessian`` of the free factors at ``x`` and the first-estimate ones at
    ``x_bar`` (in the layout's key order), plus ``A_m^T (b_c - b_m)`` from the dense ``[A | b]`` of the
    first-estimate factors at ``x_bar`` and ``x`` (module docstring).
    """

    def __init__(self, layout: DenseLayout, free_graph, fe_hessian, values: gtsam.Values,
                 first: gtsam.Values, min_diagonal: float | None = None):
        self.layout = lay = layout
        self.min_diagonal = min_diagonal     # diagonal damping (LMSettings.diagonal_damping), else lambda I
        n = lay.n
        self.augmented = _assemble(free_graph, lay.fe if lay.has_fe else None, fe_hessian, values, first, lay)
        self.H, self.g = self.augmented[:n, :n], self.augmented[:n, n].copy()   # H: a view (solve copies it)
        self.keys, self.offsets, self.dims_list, self.n, self.free = lay.keys, lay.offsets, lay.dims_list, n, lay.free

    def solve(self, lam: float) -> gtsam.VectorValues:
        H, g = self.H, self.g
        if self.free is not None:
            H, g = H[np.ix_(self.free, self.free)], g[self.free]
        A = np.array(H, order="F")   # a copy in LAPACK's order (GTSAM's augmentedHessian is column-major)
        diag = A.T.reshape(-1)[::len(g) + 1]      # a view of the diagonal (A.T is C-contiguous)
        if self.min_diagonal is None:
            diag += lam
        else:
            diag += lam * np.maximum(np.diag(H), self.min_diagonal)
        c, info = dpotrf(A, lower=0, clean=0, overwrite_a=1)
        if info != 0:
            self._raise(info - 1 if info > 0 else 0)
        x, info = dpotrs(c, g, lower=0)
        if self.free is not None:
            full = np.zeros(self.n)
            full[self.free] = x
            x = full
        out = gtsam.VectorValues()
        insert = out.insert
        for k, sl in self.layout.slices:
            insert(k, x[sl])
        return out

    def _raise(self, col: int) -> None:
        cols = np.arange(self.n) if self.free is None else self.free
        j = int(cols[min(col, len(cols) - 1)]) if len(cols) else 0
        key = next(k for k, o, d in zip(self.keys, self.offsets, self.dims_list) if o <= j < o + d)
        raise UnderconstrainedError(f"indeterminate linear system near variable {key_name(key)}: the variable is "
                                    "under-constrained or the system too poorly conditioned", (key,))

    def covariance(self, key: int) -> np.ndarray:
        """Marginal covariance of ``key`` from ``H^-1`` (no damping)."""
        j = self.offsets[self.keys.index(key)]
        d = self.dims_list[self.keys.index(key)]
        c, info = dpotrf(self.H, lower=0, clean=1)
        if info != 0:
            self._raise(info - 1)
        E = np.zeros((self.n, d))
        E[j:j + d] = np.eye(d)
        X, _ = dpotrs(c, E, lower=0)
        return X[j:j + d]



class KeyLayout:
    """Keys in a fixed order with their column offsets (a dense system's columns)."""

    def __init__(self, keys, dims: dict):
        self.keys = list(keys)
        self.dims = dims
        self.dims_list = [dims[k] for k in self.keys]
        _columns_of(self)
        self.fe_map = self.lin_cols = None


def fej_augmented_hessian(free_graph, fe_jacobian, fe_hessian, values: gtsam.Values, first: gtsam.Values,
                          layout: KeyLayout) -> np.ndarray:
    """Dense augmented ``[[H, g], [g^T, f]]`` of the FEJ quadratic of these factor graphs, in ``layout``'s
    columns (keys of the graphs outside ``layout`` are left out)."""
    return _assemble(free_graph, fe_jacobian if fe_jacobian.nrFactors() else None, fe_hessian, values, first, layout)


def fej_normal_equations(free_graph, fe_jacobian, fe_hessian, values: gtsam.Values, first: gtsam.Values,
                         layout: KeyLayout) -> tuple[np.ndarray, np.ndarray]:
    """Dense ``(H, g)`` of the FEJ system of these factor graphs, in ``layout``'s columns (keys of the
    graphs outside ``layout`` are left out)."""
    Hl = fej_augmented_hessian(free_graph, fe_jacobian, fe_hessian, values, first, layout)
    n = layout.n
    return np.ascontiguousarray(Hl[:n, :n]), Hl[:n, n].copy()


def _ordering(layout) -> gtsam.Ordering:
    o = layout.__dict__.get("ordering")
    if o is None:
        o = layout.ordering = gtsam.Ordering(layout.keys)
    return o


def _fe_map(layout, fe_keys, dims) -> list[tuple[slice, slice]] | None:
    """Runs ``(columns of [A | b] in sorted key order, their system columns)`` for the keys in ``layout``,
    adjacent keys merged into one run; ``None`` when they are the layout's keys in its order (the identity)."""
    fe_keys = [int(k) for k in fe_keys]
    if fe_keys == layout.keys:
        return None
    runs, o = [], 0
    for k in fe_keys:
        d = dims[k]
        t = layout.pos.get(k)
        if t is not None:
            j = layout.offsets[t]
            if runs and runs[-1][0].stop == o and runs[-1][1].stop == j:
                runs[-1] = (slice(runs[-1][0].start, o + d), slice(runs[-1][1].start, j + d))
            else:
                runs.append((slice(o, o + d), slice(j, j + d)))
        o += d
    return runs


def _assemble(free_graph, fe_graph, fe_hessian, values: gtsam.Values, first: gtsam.Values, layout) -> np.ndarray:
    """The augmented ``[[H, g], [g^T, f]]`` in ``layout``'s columns (module docstring; ``f`` the FEJ
    quadratic's constant ``sum ||b||^2``, GTSAM's ``augmentedHessian`` corner): one ``augmentedHessian`` of
    the free factors at ``x`` and the first-estimate ones at ``x_bar``, and ``A_m^T (b_c - b_m)``,
    ``||b_c||^2 - ||b_m||^2`` from the dense ``[A | b]`` of the first-estimate Jacobian factors
    (``fe_graph``, None: none) at ``x_bar`` and ``x``.
    What depends on the graphs' keys only is kept on ``layout`` (``lin_cols``, ``fe_map``)."""
    n = layout.n
    lin = free_graph.linearize(values)
    corr: dict = {}
    gc = None
    const = 0.0
    has_h = bool(fe_hessian.nrFactors())
    if fe_graph is not None or has_h:
        mixed = mixed_point(values, first)
        if fe_graph is not None:
            jm = fe_graph.linearize(mixed)
            lin.push_back(jm)
            Am = jm.augmentedJacobian()
            b_m, b_c = Am[:, -1], fe_graph.linearize(values).augmentedJacobian()[:, -1]
            gc = Am[:, :-1].T @ (b_c - b_m)
            const = float(b_c @ b_c - b_m @ b_m)
            if layout.fe_map is None:
                layout.fe_map = _fe_map(layout, jm.keyVector(), layout.dims) or _IDENTITY
        if has_h:
            hm = fe_hessian.linearize(mixed)
            lin.push_back(hm)
            const += hessian_correction(hm, fe_hessian.linearize(values), layout.dims, corr)
    if layout.lin_cols is None:
        lk = lin.keyVector()
        layout.lin_cols = _FULL if len(lk) == len(layout.keys) else _Columns(lk, layout)
    if layout.lin_cols is _FULL:
        Hl = lin.augmentedHessian(_ordering(layout))
    else:
        cols = layout.lin_cols
        Hm = lin.augmentedHessian(cols.ordering)
        m = len(cols.cols)
        Hl = np.zeros((n + 1, n + 1))
        # the graph's keys outside the layout (frozen ones) come after its keys in Hm: the linear
        # term and the constant are Hm's last column (dx = 0 on the keys left out)
        Hl[cols.grid] = Hm[:m, :m]
        Hl[cols.cols, n] = Hl[n, cols.cols] = Hm[:m, -1]
        Hl[n, n] = Hm[-1, -1]
    if gc is not None:
        if layout.fe_map is _IDENTITY:
            Hl[:n, n] += gc
        else:
            col = Hl[:, n]
            for src, dst in layout.fe_map:
                col[dst] += gc[src]
    for k, gk in corr.items():
        t = layout.pos.get(k)
        if t is not None:
            j = layout.offsets[t]
            Hl[j:j + len(gk), n] += gk
    Hl[n, :n] = Hl[:n, n]
    Hl[n, n] += const
    return Hl
