"""Marginalization of ``x_M`` into priors on the Markov blanket ``x_R`` by GTSAM's partial elimination.

The factors touching ``x_M`` are linearized by the FEJ rule (:mod:`fejgraph.engine.linearize`;
the keys of ``x_R`` that have no first estimate get one just before, equal to their estimate)
and ``x_M`` is eliminated with ``GaussianFactorGraph.eliminatePartialMultifrontal``. What
remains is the Schur complement over ``x_R`` (Dong-Si & Mourikis eq. 11-12, Chen et al.
eq. 39-40): information ``A_RR - A_RM A_MM^-1 A_MR``, linear term ``b_R - A_RM A_MM^-1 b_M``.

Each remaining factor becomes a ``gtsam.LinearContainerFactor`` anchored at the current estimate
``x_hat_R(k)``, where its linear term was evaluated. Its error at a later estimate is that of
``A_p (x_R (-) x_hat_R(k)) - b_p`` (GTSAM's ``LinearContainerFactor::linearize``: ``b`` shifted by
``A_p delta``), with ``A_p`` constant: evaluated at the first estimates (FEJ), or at the estimates
of time ``k`` (STANDARD), which is the inconsistency FEJ removes.

Before eliminating, ``x_M`` must be determined by its factors: the information block ``H_MM`` is
tested with a diagonally scaled Cholesky (a pivot below ``rank_tol`` relative to its diagonal
means a direction of ``x_M`` that no factor fixes); the error names the keys.
"""
from __future__ import annotations

import gtsam
import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from fejgraph.errors import UnderconstrainedError, key_name
from fejgraph.gtsam_smoothers import gtsam_errors

__all__ = ["check_determined", "eliminate_to_priors", "schur_prior", "RANK_TOL", "SCHUR_MAX_KEYS", "retirable",
           "linear_rows", "check_points_determined", "marginalize_linear_points", "retire_and_marginalize",
           "keep_retire", "retired_keys"]

#: blankets of at most this many keys are marginalized densely (GTSAM's Python HessianFactor
#: constructors take at most three keys); larger ones by GTSAM's partial elimination
SCHUR_MAX_KEYS = 3

#: relative Cholesky pivot of the diagonally scaled ``H_MM`` below which ``x_M`` is under-constrained
RANK_TOL = 1e-12


def _determined(H_MM: np.ndarray, rank_tol: float):
    """The Cholesky factor of ``H_MM`` if every pivot of the diagonally scaled ``H_MM`` exceeds
    ``rank_tol``, else ``None``. One factorization of ``H_MM`` itself: the scaled matrix's pivots are
    ``L_jj^2 / H_jj`` (the scaling multiplies ``L``'s rows by ``1 / sqrt(H_jj)``)."""
    diag = H_MM.diagonal().tolist()
    if not diag or min(diag) <= 0.0:
        return None
    c, info = dpotrf(H_MM, lower=0, clean=1)
    if info != 0 or any(p * p <= rank_tol * h for p, h in zip(c.diagonal().tolist(), diag)):
        return None
    return c


def _raise_undetermined(keys_M, rank_tol: float):
    names = ", ".join(key_name(k) for k in keys_M)
    raise UnderconstrainedError(f"marginalized states are under-constrained (a Cholesky pivot of x_M's information "
                                f"<= {rank_tol:g} relative to its diagonal) among: {names}", tuple(keys_M))


def schur_prior(Hl: np.ndarray, keys_M, keys_R, dims: dict, values: gtsam.Values, rank_tol: float = RANK_TOL):
    """Dense marginalization of the leading ``keys_M`` block of the augmented ``Hl = [[H, g], [g^T, f]]``
    (Dong-Si & Mourikis eq. 11-12): ``H_p = H_RR - H_RM H_MM^-1 H_MR``, ``g_p = g_R - H_RM H_MM^-1 g_M``,
    ``f_p = f - g_M^T H_MM^-1 g_M`` (the minimum over ``x_M``, so the prior's error is the marginalized
    cost's), as one ``LinearContainerFactor`` over ``keys_R`` (at most three keys) anchored at ``values``;
    raises if ``x_M`` is under-determined."""
    dm = 0
    for k in keys_M:
        dm += dims[k]
    if not dm:
        return []
    H_MM = Hl[:dm, :dm]
    c = _determined(H_MM, rank_tol)          # one Cholesky for the test and the solve
    if c is None:
        _raise_undetermined(keys_M, rank_tol)
    if not keys_R:
        return []
    X, _ = dpotrs(c, Hl[:dm, dm:], lower=0)
    P = Hl[dm:, dm:] - Hl[dm:, :dm] @ X
    P = 0.5 * (P + P.T)
    r = P.shape[0] - 1
    gp, fp = P[:r, r], max(float(P[r, r]), 0.0)     # f_p >= 0 in exact arithmetic (a sum of squares' minimum)
    if len(keys_R) == 1:
        f = gtsam.HessianFactor(keys_R[0], P[:r, :r], gp, fp)
    else:
        o1 = dims[keys_R[0]]
        a, b = slice(0, o1), slice(o1, o1 + dims[keys_R[1]])
        if len(keys_R) == 2:
            f = gtsam.HessianFactor(keys_R[0], keys_R[1], P[a, a], P[a, b], gp[a], P[b, b], gp[b], fp)
        else:
            e = slice(b.stop, r)
            f = gtsam.HessianFactor(keys_R[0], keys_R[1], keys_R[2], P[a, a], P[a, b], P[a, e], gp[a],
                                    P[b, b], P[b, e], gp[b], P[e, e], gp[e], fp)
    return [gtsam.LinearContainerFactor(f, values.extract(list(keys_R)))]


def check_determined(lin: gtsam.GaussianFactorGraph, keys_M, dims: dict, rank_tol: float = RANK_TOL) -> None:
    """Raise :class:`UnderconstrainedError` if the information of ``keys_M`` in ``lin`` is singular."""
    order = gtsam.Ordering(list(keys_M))         # the other keys follow (GTSAM completes a partial ordering)
    dm = sum(dims[k] for k in keys_M)
    H_MM = lin.augmentedHessian(order)[:dm, :dm]
    if _determined(H_MM, rank_tol) is None:
        _raise_undetermined(keys_M, rank_tol)


def _cholesky_pivots(S: np.ndarray) -> np.ndarray:
    """Pivots ``L_jj^2`` of the Cholesky factorization of ``S`` (all zero when it fails)."""
    c, info = dpotrf(S, lower=0, clean=0)
    if info != 0:
        return np.zeros(S.shape[0])
    return np.diagonal(c) ** 2


def eliminate_to_priors(lin: gtsam.GaussianFactorGraph, keys_M, values: gtsam.Values, qr: bool = False) -> list:
    """``x_M`` eliminated from ``lin``: the remaining factors combined into one ``LinearContainerFactor`` on
    ``x_R``, anchored at ``values`` (the linear-term corrections on ``x_R`` alone are folded in with it).
    ``qr``: eliminate by Householder QR (``lin`` all Jacobian factors); the prior is then a Jacobian factor."""
    order = gtsam.Ordering(list(keys_M))
    with gtsam_errors():
        _, rem = (lin.eliminatePartialMultifrontal(order, gtsam.EliminateQR) if qr
                  else lin.eliminatePartialMultifrontal(order))
    kept = gtsam.GaussianFactorGraph()
    for i in range(rem.size()):
        f = rem.at(i)
        if f is not None and not f.empty():
            kept.push_back(f)
    if not kept.size():
        return []
    if kept.size() == 1:
        f = kept.at(0)
    elif qr:
        f = gtsam.JacobianFactor(kept)
    else:
        f = gtsam.HessianFactor(kept)
    return [gtsam.LinearContainerFactor(f, values.extract([int(k) for k in f.keys()]))]


# ---------------------------------------------------------------------------- KEEP with retired poses
# KEEP eliminates a leaving pose x with the landmarks no remaining pose observes; the prior it leaves on
# the landmarks x shares with the window is dense over all of them, and each later marginalization folds
# it into the next (hundreds of landmarks on KITTI 00 at window 40), so every solve factors it densely.
# Its information is the window's rows of x with x eliminated; keeping x as a variable whose factors are
# those rows (linear, constant Jacobians) and eliminating it only once no row reaches a landmark of the
# window gives the same cost after minimizing over x, with every landmark still on rows of one pose each.

_UNIT: dict[int, object] = {}


def _unit(m: int):
    u = _UNIT.get(m)
    if u is None:
        u = _UNIT[m] = gtsam.noiseModel.Unit.Create(m)
    return u


def retired_keys(core) -> set[int]:
    """The retired keys of ``core`` (:func:`retire_and_marginalize`) still in its window."""
    reg = core.__dict__.get("_retired")
    if not reg:
        return set()
    reg.difference_update([k for k in reg if not core.exists(k)])
    return set(reg)


def _row_slots(core, keys) -> list[int]:
    """Slots on ``keys`` that are not already linear (marginal priors and linear containers stay as they are)."""
    return sorted(i for i in core.slots_touching(keys)
                  if i not in core.prior_slots and not isinstance(core.factors[i], gtsam.LinearContainerFactor))


def retirable(core, clones) -> bool:
    """Whether :func:`retire_and_marginalize` applies: FEJ or STANDARD, and every factor on ``clones``
    that is not linear already is a ``NoiseModelFactor`` with an unconstrained model on at most three keys."""
    from fejgraph.variants import Variant

    if core.variant not in (Variant.FEJ, Variant.STANDARD):
        return False
    for c in clones:
        if not core.exists(int(c)) or int(c) in core.frozen:
            return False
    for i in _row_slots(core, clones):
        f = core.factors[i]
        if not isinstance(f, gtsam.NoiseModelFactor) or len(core.slot_keys[i]) > 3:
            return False
        m = f.noiseModel()
        if m is None or m.isConstrained():
            return False
    return True


def linear_rows(core, slots) -> list:
    """Each factor at ``slots`` as its linear rows: a ``LinearContainerFactor`` holding the whitened
    ``JacobianFactor`` ``(A(x_bar), b(x))`` (FEJ: ``A`` at the mixed point, ``b`` at the estimate;
    STANDARD: both at the estimate), anchored at the estimate; its error at a later ``x`` is
    ``0.5 ||A (x (-) x_hat) - b||^2``, the factor's linearization KEEP's marginalization would use."""
    if not slots:
        return []
    g = gtsam.NonlinearFactorGraph()
    for i in slots:
        g.push_back(core.factors[i])
    # the estimate and the mixed point on these factors' keys only (a copy of the window's values costs more)
    keys = sorted({k for i in slots for k in core.slot_keys[i]})
    here = core.values.extract(keys)
    jc = g.linearize(here)
    fe = [k for k in keys if core.first.exists(k)]
    jm = jc
    if fe:
        mixed = gtsam.Values(here)
        mixed.update(core.first.extract(fe))
        jm = g.linearize(mixed)
    out = gtsam.GaussianFactorGraph()
    dims = core.dims
    for n, i in enumerate(slots):
        Am = jm.at(n).augmentedJacobian()
        bc = jc.at(n).augmentedJacobian()[:, -1] if jm is not jc else Am[:, -1]
        args, o = [], 0
        for k in core.slot_keys[i]:
            d = dims[k]
            args += [k, Am[:, o:o + d]]
            o += d
        out.push_back(gtsam.JacobianFactor(*args, bc, _unit(len(bc))))
    rows = gtsam.LinearContainerFactor.ConvertLinearGraph(out, here)
    return [rows.at(n) for n in range(rows.size())]


def _point_information(lin: gtsam.GaussianFactorGraph, points: list[int], dims: dict) -> np.ndarray:
    """``(n, 3, 3)`` information of each of ``points`` from the Jacobian factors of ``lin`` (one sparse pass)."""
    keys = sorted(int(k) for k in lin.keyVector())
    offs = np.cumsum([0] + [dims[k] for k in keys])
    index = {p: t for t, p in enumerate(points)}
    col_p = np.full(int(offs[-1]) + 1, -1, np.int64)
    col_c = np.zeros(int(offs[-1]) + 1, np.int64)
    for k, o in zip(keys, offs[:-1]):
        t = index.get(k)
        if t is not None:
            col_p[o:o + 3] = t
            col_c[o:o + 3] = np.arange(3)
    S = lin.sparseJacobian_()
    i, j, s = S[0].astype(np.int64) - 1, S[1].astype(np.int64) - 1, S[2]
    sel = col_p[j] >= 0
    i, j, s = i[sel], j[sel], s[sel]
    out = np.zeros((len(points), 3, 3))
    if not len(i):
        return out
    rows = int(i.max()) + 1
    M = np.zeros((rows, 3))
    M[i, col_c[j]] = s
    row_p = np.full(rows, -1, np.int64)
    row_p[i] = col_p[j]
    ok = row_p >= 0
    outer = (M[ok, :, None] * M[ok, None, :]).reshape(-1, 9)
    out += np.bincount((row_p[ok][:, None] * 9 + np.arange(9)).ravel(), outer.ravel(),
                       minlength=9 * len(points)).reshape(-1, 3, 3)
    return out


def check_points_determined(info: np.ndarray, points, rank_tol: float = RANK_TOL) -> None:
    """:func:`check_determined` for points that share no factor: the test on each 3x3 block of the
    block-diagonal ``H_MM`` (the same pivots as the whole matrix's)."""
    d = np.sqrt(np.maximum(np.einsum("nii->ni", info), 0.0))
    bad = ~np.all(d > 0.0, axis=1)
    good = np.flatnonzero(~bad)
    if len(good):
        S = info[good] / (d[good, :, None] * d[good, None, :])
        piv = np.zeros((len(good), 3))
        try:
            piv = np.einsum("nii->ni", np.linalg.cholesky(S)) ** 2
        except np.linalg.LinAlgError:
            for t, n in enumerate(good):
                piv[t] = _cholesky_pivots(S[t])
        bad[good[np.any(piv <= rank_tol, axis=1)]] = True
    if bad.any():
        names = ", ".join(key_name(points[n]) for n in np.flatnonzero(bad)[:10])
        raise UnderconstrainedError(f"marginalized states are under-constrained (information of x_M singular) "
                                    f"among: {names}", tuple(points[n] for n in np.flatnonzero(bad)))


def marginalize_linear_points(core, points) -> list[int]:
    """Marginalize ``points`` (3-dimensional keys no factor shares, every factor on them a linear row, no
    marginal prior) by GTSAM's partial elimination: one prior on the keys they share rows with. Returns the
    new prior slots; falls back to ``core.marginalize`` when a factor breaks those conditions."""
    points = sorted(int(k) for k in points)
    pset = set(points)
    slots = sorted(core.slots_touching(points))
    for i in slots:
        f = core.factors[i]
        if i in core.prior_slots or not isinstance(f, gtsam.LinearContainerFactor) or not f.isJacobian() \
                or sum(1 for k in core.slot_keys[i] if k in pset) > 1:
            return list(core.marginalize(points).prior_slots)
    g = gtsam.NonlinearFactorGraph()
    for i in slots:
        g.push_back(core.factors[i])
    lin = g.linearize(core.values)
    check_points_determined(_point_information(lin, points, core.dims), points)
    priors = eliminate_to_priors(lin, points, core.values)
    core.discard(points)
    new = core.add_factors(priors)
    core.prior_slots.update(new)
    return new


def retire_and_marginalize(core, clones, gone):
    """KEEP for pose-only clones with the clones *retired* instead of eliminated (module section above).

    Each factor on ``clones`` (not linear already) is replaced by its :func:`linear_rows`, after the
    clones' neighbours (except ``gone``) record first estimates as KEEP's marginalization records them
    (FEJ). The clones stay as variables with only linear factors. Then what KEEP marginalizes is
    marginalized: the landmarks ``gone`` (those no remaining pose observes; :func:`marginalize_linear_points`),
    and every retired key left without a row to a landmark of the window (only priors).
    The cost minimized over the retired keys is KEEP's: the same rows, eliminated in another order; the
    Levenberg-Marquardt path differs (the retired keys are damped variables). Atomic. Returns the
    :class:`~fejgraph.engine.smoother.Marginalization` (``keys_M``: ``gone`` and the retired keys eliminated;
    ``prior_slots``: the rows' and priors' slots)."""
    from fejgraph.engine.smoother import Marginalization
    from fejgraph.variants import Variant

    clones = [int(c) for c in clones]
    gone = sorted(int(k) for k in gone)
    cset, gset = set(clones), set(gone)
    with core.transaction():
        keys_R = sorted(core.neighbors(clones) - cset)
        new_fe = core.record_first_estimates([k for k in keys_R if k not in gset]) \
            if core.variant is Variant.FEJ else []
        slots = _row_slots(core, clones)
        rows = linear_rows(core, slots)
        removed = core.remove_factors(slots)
        row_slots = core.add_factors(rows)
        reg = core.__dict__.setdefault("_retired", set())
        reg.update(clones)
        prior_slots = list(row_slots)
        if gone:
            prior_slots += marginalize_linear_points(core, gone)
        done = []
        for r in sorted(retired_keys(core)):
            if all(i in core.prior_slots or all(k == r for k in core.slot_keys[i]) for i in core.key_slots[r]):
                done.append(r)
        if done:
            prior_slots += list(core.marginalize(done).prior_slots)
            reg.difference_update(done)
    return Marginalization(tuple(gone + done), tuple(k for k in keys_R if k not in gset), tuple(new_fe),
                           tuple(removed), tuple(s for s in prior_slots if core.factors[s] is not None))


def keep_retire(core, clones):
    """KEEP for pose-only clones by :func:`retire_and_marginalize` (the landmarks no remaining pose observes
    leave with them), or ``None`` where it does not apply (:func:`retirable`: then use KEEP's elimination)."""
    from fejgraph.landmarks import landmark_observers

    clones = [int(c) for c in clones]
    if not retirable(core, clones):
        return None
    cset = set(clones)
    obs = landmark_observers(core, clones)
    return retire_and_marginalize(core, clones, [lm for lm in sorted(obs) if obs[lm] <= cset])
