"""First-estimates linearization of a whole window in GTSAM's C++, one call per factor set.

FEJ rule (Huang et al.; Dong-Si & Mourikis eq. 19-22; Chen et al. eq. 44-46): every factor's
residual is evaluated at the current estimate ``x``; its Jacobian at the *mixed point*
``x_bar`` (the first estimate of each key that has one, the current estimate of the others).
The linear factor of a factor ``f`` is then ``|| A(x_bar) dx + e(x) ||^2``.

In bulk, with GTSAM's own linearization (``NonlinearFactorGraph.linearize``, C++):

- *free* factors (no key with a first estimate) are linearized at ``x``: exact;
- *first-estimate* factors are linearized at ``x_bar``, giving ``A_m = A(x_bar)`` and
  ``b_m = -e(x_bar)``, and again at ``x`` for ``b_c = -e(x)``. The quadratic
  ``||A_m dx - b_c||^2 = dx^T A_m^T A_m dx - 2 dx^T A_m^T b_c + const`` differs from the one
  of ``(A_m, b_m)`` only in its linear term, by ``A_m^T (b_c - b_m)``. That difference is added
  per key as a ``HessianFactor`` with zero information and linear term
  ``g_k = sum_f A_mk^T (b_c - b_m)`` (GTSAM's Hessian error is ``0.5 dx^T G dx - dx^T g + 0.5 f``).
  So the sum of the window's linear factors is exactly the FEJ quadratic, with GTSAM's Jacobian
  factors (any key count) unchanged. Its constant is corrected too, by ``||b_c||^2 - ||b_m||^2``
  (carried by one of those factors): eliminating a marginalized block leaves a prior whose constant
  is then the minimum of the marginalized factors' FEJ quadratic (non-negative), so the window's
  error, and the relative decrease Levenberg-Marquardt stops on, are those of the true cost.
- factors that linearize to a ``HessianFactor`` (smart factors): information ``G`` at
  ``x_bar``, linear term ``g`` and constant ``f`` at ``x`` (the corrections ``g(x) - g(x_bar)``,
  ``f(x) - f(x_bar)``).

Robust noise models: GTSAM reweights a factor's rows by ``sqrt(w(e))`` at the point it is
linearized at, so ``A_m`` carries the weight at ``x_bar`` and ``b_c`` the weight at ``x``.
"""
from __future__ import annotations

import gtsam
import numpy as np

__all__ = ["linearize_window", "mixed_point"]

_ZEROS: dict[int, np.ndarray] = {}
#: up to this many factors the correction is computed from dense ``[A | b]`` (fewer calls than the sparse pass)
SMALL_GRAPH = 64


def _zeros(d: int) -> np.ndarray:
    z = _ZEROS.get(d)
    if z is None:
        z = _ZEROS[d] = np.zeros((d, d))
    return z


def mixed_point(values: gtsam.Values, first: gtsam.Values) -> gtsam.Values:
    """``x_bar``: ``values`` with every first estimate written over it."""
    mixed = gtsam.Values(values)
    if first.size():
        mixed.update(first)
    return mixed


def _scatter(corr: dict, keys, dims: dict, dg: np.ndarray) -> None:
    o = 0
    for k in keys:
        d = dims[k]
        acc = corr.get(k)
        corr[k] = dg[o:o + d].copy() if acc is None else acc + dg[o:o + d]
        o += d


def jacobian_correction(jm: gtsam.GaussianFactorGraph, jc: gtsam.GaussianFactorGraph, dims: dict, corr: dict) -> float:
    """Add ``A_m^T (b_c - b_m)`` per key to ``corr``, for graphs of Jacobian factors; returns the
    constant's correction ``||b_c||^2 - ||b_m||^2``.

    Up to :data:`SMALL_GRAPH` factors from the dense ``[A | b]`` of each graph (``augmentedJacobian``,
    columns in sorted key order); beyond, from ``sparseJacobian_``'s ``[i, j, s]`` triplets (1-based)
    of the whitened ``[A | b]``, columns in sorted key order too. The rows of ``jm`` and ``jc`` are
    the same factors' rows.
    """
    if jm.size() <= SMALL_GRAPH:
        keys = jm.keyVector()
        if not len(keys):
            return 0.0
        Am = jm.augmentedJacobian()
        b_m, b_c = Am[:, -1], jc.augmentedJacobian()[:, -1]
        g = Am[:, :-1].T @ (b_c - b_m)
        o = 0
        for k in keys:
            d = dims[k]
            acc = corr.get(k)
            corr[k] = g[o:o + d] if acc is None else acc + g[o:o + d]
            o += d
        return float(b_c @ b_c - b_m @ b_m)
    keys = sorted(int(k) for k in jm.keyVector())
    if not keys:
        return 0.0
    offs = np.cumsum([0] + [dims[k] for k in keys])
    n = int(offs[-1])
    Sm, Sc = jm.sparseJacobian_(), jc.sparseJacobian_()
    im, jmc, sm = Sm[0].astype(np.int64) - 1, Sm[1].astype(np.int64) - 1, Sm[2]
    bm, bc = jmc == n, Sc[1] == n + 1
    rows = int(im[-1]) + 1 if len(im) else 0
    rows = max(rows, int(Sc[0][-1]) if Sc.shape[1] else 0)
    r = np.bincount(Sc[0][bc].astype(np.int64) - 1, Sc[2][bc], minlength=rows) \
        - np.bincount(im[bm], sm[bm], minlength=rows)
    a = ~bm
    g = np.bincount(jmc[a], weights=sm[a] * r[im[a]], minlength=n)
    for t, k in enumerate(keys):
        piece = g[offs[t]:offs[t + 1]]
        if piece.any():
            acc = corr.get(k)
            corr[k] = piece if acc is None else acc + piece
    sc_b, sm_b = Sc[2][bc], sm[bm]
    return float(sc_b @ sc_b - sm_b @ sm_b)


def hessian_correction(hm: gtsam.GaussianFactorGraph, hc: gtsam.GaussianFactorGraph, dims: dict, corr: dict) -> float:
    """Add ``g(x) - g(x_bar)`` per key to ``corr``, factor by factor (Hessian-form factors); returns the
    constant's correction ``sum f(x) - f(x_bar)``."""
    const = 0.0
    for i in range(hm.size()):
        fm = hm.at(i)
        if fm is None:
            continue
        fc, fm = gtsam.HessianFactor(hc.at(i)), gtsam.HessianFactor(fm)
        _scatter(corr, fm.keys(), dims, np.asarray(fc.linearTerm(), float).ravel()
                 - np.asarray(fm.linearTerm(), float).ravel())
        const += float(fc.constantTerm()) - float(fm.constantTerm())
    return const


def correction_factors(corr: dict, const: float = 0.0) -> gtsam.GaussianFactorGraph:
    """One ``HessianFactor(k, 0, g_k, 0)`` per key: the linear terms that make the quadratic FEJ's; the
    first carries the constant's correction ``const`` (GTSAM's Hessian error ``0.5 (f - 2 x^T g + x^T G x)``)."""
    out = gtsam.GaussianFactorGraph()
    for k, g in corr.items():
        out.push_back(gtsam.HessianFactor(k, _zeros(len(g)), g, const))
        const = 0.0
    return out


def linearize_window(free_graph: gtsam.NonlinearFactorGraph, fe_jacobian: gtsam.NonlinearFactorGraph,
                     fe_hessian: gtsam.NonlinearFactorGraph, values: gtsam.Values, first: gtsam.Values, dims: dict,
                     gradient: bool = True) -> gtsam.GaussianFactorGraph:
    """The window's FEJ linear system as one ``GaussianFactorGraph`` (module docstring).

    ``free_graph``: the factors on no first-estimate key, linearized at ``values``;
    ``fe_jacobian`` / ``fe_hessian``: those on one, in Jacobian form (``NoiseModelFactor``) and
    Hessian form (smart factors), linearized at the mixed point with the residual-at-``values``
    correction. Null entries (holes) are allowed. ``gradient=False`` leaves the correction out
    (the information matrix is the same; enough for covariances).
    """
    lin = free_graph.linearize(values)
    if not (fe_jacobian.nrFactors() or fe_hessian.nrFactors()):
        return lin
    mixed = mixed_point(values, first)
    corr: dict = {}
    const = 0.0
    for graph, correct in ((fe_jacobian, jacobian_correction), (fe_hessian, hessian_correction)):
        if not graph.nrFactors():
            continue
        jm = graph.linearize(mixed)
        lin.push_back(jm)
        if gradient:
            const += correct(jm, graph.linearize(values), dims, corr)
    if gradient and not corr and const:
        k = int(lin.keyVector()[0])
        corr[k] = np.zeros(dims[k])
    if corr:
        lin.push_back(correction_factors(corr, const))
    return lin
