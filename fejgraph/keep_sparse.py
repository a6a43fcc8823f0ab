"""KEEP with the leaving pose's elimination deferred: the same marginal information, kept sparse.

KEEP (:func:`fejgraph.policies.keep_marginalize`) eliminates a leaving pose ``x`` with the landmarks
no remaining pose observes, and leaves a prior on the landmarks ``L`` it shares with the window.
That prior is dense: the Schur complement ``Lambda_LL - Lambda_Lx Lambda_xx^-1 Lambda_xL`` couples
every pair of ``L``, and each later marginalization folds the old prior into the new one, so it
spans every landmark that some marginalized pose observed and the window still tracks (550-615
landmarks, 1650-1845 columns, on KITTI 00 at window 40). Every solve then factors a dense matrix of
that size and every marginalization a QR of it: 2-3 s a step.

Its information, however, is block-diagonal plus a term of rank 6 per marginalized pose that still
observes a landmark of the window (Dong-Si & Mourikis eq. 17-18 with ``x`` eliminated last). So
here ``x`` is *retired* instead of eliminated: it is replaced by a 6-vector ``d`` (zero), and each of
its factors by the whitened rows KEEP would have eliminated, ``e = b + J_d d + J_l (l (-) l_hat)``
(Jacobian at the mixed point, residual ``b`` at the current estimate, ``l_hat`` the current
estimate; :class:`LinearRow` for a pose-landmark factor, a :class:`~fejgraph.prior.LinearPrior`
otherwise). The landmarks KEEP marginalizes (no remaining pose observes them) are marginalized now,
and with them every retired ``d`` none of whose rows reaches a landmark of the window: a prior on
the other retired vectors only (6 per pose, 6-22 poses on KITTI 00). The landmarks stay
point-only, so the solve eliminates them by the Schur complement as if there were no prior.

Minimizing over the retired ``d`` (the cost is quadratic in them, with constant Jacobians) gives
KEEP's cost exactly: the same rows, evaluated at the same points and times, eliminated in another
order. First estimates are recorded as KEEP records them (the leaving pose's neighbours, before
its rows are evaluated). What differs is the Levenberg-Marquardt path: the retired ``d`` are
variables of the iteration (damped, and not at their minimum between steps), so estimates agree
with KEEP's to the optimizer's tolerance, not to rounding. FIXED (which freezes the neighbours) and
windows with native factors on the leaving pose use KEEP's elimination unchanged.

It is opt-in per smoother (:func:`enable`; ``fejgraph kitti`` turns it on): under FEJ the
iteration stops where its cost test stops it, which depends on the path, so a study's seeded
estimates would move by the optimizer's tolerance (measured: 1e-5..1e-3 m on 20 s VO runs) and
STANDARD's, whose NEES is dominated by a few overconfident steps, by more.
"""
from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import gtsam
import numpy as np

from fejgraph.linearize import prior_error
from fejgraph.prior import LinearPrior, eliminate
from fejgraph.smoother import FEJ_KINDS, MarginalizationResult, SlidingWindowSmoother
from fejgraph.state import BIAS, KIND_DIM, POINT, POSE
from fejgraph.variants import Variant

__all__ = ["LinearRow", "RETIRED_SYMBOL", "linear_row_kernel", "is_linear_row", "retire_and_marginalize",
           "eliminate_points", "retired_keys", "supports", "enable", "enabled"]

#: Symbol character of the retired poses' 6-vectors (``q0, q1, ...`` per smoother).
RETIRED_SYMBOL = "q"


@dataclass(frozen=True)
class LinearRow:
    """A linearized factor on a 6-vector ``d`` and a point ``p``: ``e = b + J_d d + J_p (p - p_hat)``.

    Jacobians are constant (``J_d``, ``J_p``, at any point and for every variant), as a
    :class:`~fejgraph.prior.LinearPrior`'s; measurements ``b (N, m)``, ``Jd (N, m, 6)``,
    ``Jp (N, m, 3)``, ``p_hat (N, 3)``; rows already whitened (unit sqrt information).
    """

    residual_dim: int
    key_types: tuple = (BIAS, POINT)
    key_dims: tuple = (6, 3)

    def evaluate(self, meas, cur, lin=None, jacobians=True):
        e = (meas["b"] + np.einsum("nij,nj->ni", meas["Jd"], cur[0])
             + np.einsum("nij,nj->ni", meas["Jp"], cur[1] - meas["p_hat"]))
        return e, ([meas["Jd"], meas["Jp"]] if jacobians else None)


_ROW_KERNELS: dict[int, LinearRow] = {}


def linear_row_kernel(m: int) -> LinearRow:
    """The one :class:`LinearRow` kernel of residual dimension ``m`` (one factor group per dimension)."""
    return _ROW_KERNELS.setdefault(int(m), LinearRow(int(m)))


def is_linear_row(kernel) -> bool:
    return isinstance(kernel, LinearRow)


_retired: "weakref.WeakKeyDictionary[SlidingWindowSmoother, list]" = weakref.WeakKeyDictionary()


def retired_keys(smoother: SlidingWindowSmoother) -> set[int]:
    """The retired 6-vectors currently in the smoother."""
    reg = _retired.get(smoother)
    return set() if reg is None else {k for k in reg[1] if smoother.exists(k)}


def _new_retired_key(smoother) -> int:
    reg = _retired.setdefault(smoother, [0, set()])
    while True:
        key = int(gtsam.Symbol(RETIRED_SYMBOL, reg[0]).key())
        reg[0] += 1
        if not smoother.exists(key) and key not in smoother.marginalized:
            reg[1].add(key)
            return key


_enabled: "weakref.WeakSet[SlidingWindowSmoother]" = weakref.WeakSet()


def enable(smoother: SlidingWindowSmoother, on: bool = True) -> None:
    """Make :func:`fejgraph.policies.keep_marginalize` retire this smoother's poses (by default it eliminates them)."""
    (_enabled.add if on else _enabled.discard)(smoother)


def enabled(smoother) -> bool:
    return smoother in _enabled


def _vision_columns(kernel):
    """``(pose column, point column)`` of a pose-landmark kernel, else None."""
    kt = tuple(kernel.key_types)
    if kt.count(POSE) == 1 and kt.count(POINT) == 1 and len(kt) == 2:
        return kt.index(POSE), kt.index(POINT)
    return None


def supports(smoother: SlidingWindowSmoother, clones) -> bool:
    """Whether :func:`retire_and_marginalize` applies: FEJ or STANDARD, every clone a pose, no native factor on one."""
    if not isinstance(smoother, SlidingWindowSmoother) or smoother.variant not in (Variant.FEJ, Variant.STANDARD):
        return False
    cset = {int(c) for c in clones}
    if not all(smoother.exists(c) and smoother.state.kind(c) == POSE for c in cset):
        return False
    return not any(cset.intersection(ks) for _, ks in smoother.native)


def eliminate_points(smoother: SlidingWindowSmoother, points) -> int:
    """Marginalize ``points``, each touched only by :class:`LinearRow` rows, landmark by landmark.

    The rows of one point ``[J_d J_p | e]`` (``e`` at the current estimate) are reduced by a QR of
    its own columns (:func:`fejgraph.prior.eliminate`, with its rank test), which leaves rows on its
    retired vectors only; all of those, stacked, are reduced once more to one
    :class:`~fejgraph.prior.LinearPrior` on the retired vectors, anchored at their current values. The
    same Schur complement as one elimination of every point at once (the points share no row), at
    the cost of small QRs. Returns the prior's rows; falls back to ``smoother.marginalize`` when
    another factor or a prior touches a point.
    """
    points = sorted(int(k) for k in points)
    touch = smoother.factors_touching(points)
    groups = [(gid, m) for gid, m in touch["groups"].items() if m.any()]
    if touch["native"] or touch["priors"] or any(not is_linear_row(smoother.groups[gid].kernel) for gid, _ in groups):
        return smoother.marginalize(points).prior_rows
    st = smoother.state
    keys, E, Jd, Jp = [], [], [], []
    for gid, mask in groups:
        sub = smoother.groups[gid].select(mask)
        e, H = sub.evaluate(st, False)
        keys.append(np.repeat(sub.keys, e.shape[1], axis=0))
        E.append(e.reshape(-1))
        Jd.append(H[0].reshape(-1, 6))
        Jp.append(H[1].reshape(-1, 3))
    keys, E, Jd, Jp = (np.concatenate(a) for a in (keys, E, Jd, Jp))
    order = np.argsort(keys[:, 1], kind="stable")
    keys, E, Jd, Jp = keys[order], E[order], Jd[order], Jp[order]
    cuts = np.flatnonzero(np.diff(keys[:, 1])) + 1
    dkeys = sorted(set(keys[:, 0].tolist()))
    col = {d: 6 * i for i, d in enumerate(dkeys)}
    parts_A, parts_b, const = [], [], 0.0
    for sl in np.split(np.arange(len(keys)), cuts):
        ds = sorted(set(keys[sl, 0].tolist()))
        J_R = np.zeros((len(sl), 6 * len(ds)))
        at = {d: 6 * i for i, d in enumerate(ds)}
        for n, (d, j) in enumerate(zip(keys[sl, 0].tolist(), Jd[sl])):
            J_R[n, at[d]:at[d] + 6] = j
        A, b, c = eliminate(Jp[sl], J_R, E[sl], (int(keys[sl[0], 1]),), return_constant=True)
        const += c
        full = np.zeros((len(b), 6 * len(dkeys)))
        for d in ds:
            full[:, col[d]:col[d] + 6] = A[:, at[d]:at[d] + 6]
        parts_A.append(full)
        parts_b.append(b)
    A, b, c = eliminate(np.zeros((sum(len(x) for x in parts_b), 0)), np.vstack(parts_A), np.concatenate(parts_b),
                        return_constant=True)
    parr = np.asarray(points, np.int64)
    smoother.remove_factors(lambda K: np.isin(K, parr).any(axis=1))
    st.remove(points)
    smoother.marginalized.update(points)
    for g in smoother.groups.values():
        g._slots = None
    smoother.marginal_constant += const + c
    smoother._changed()
    if len(b):
        smoother.add_prior(LinearPrior(tuple(dkeys), (6,) * len(dkeys), A, b, {d: st.value(d) for d in dkeys}))
    return len(b)


def retire_and_marginalize(smoother: SlidingWindowSmoother, clones, gone) -> MarginalizationResult:
    """Retire the pose keys ``clones`` (module docstring) and marginalize the landmarks ``gone`` (those
    no remaining pose observes) with every retired vector left without a landmark of the window.

    Atomic (:meth:`SlidingWindowSmoother.transaction`). Returns a :class:`MarginalizationResult`:
    ``keys_M`` the clones, ``gone`` and the retired vectors eliminated; ``keys_R`` the keys the
    clones shared factors with; ``prior_rows`` the rows of the prior made, or if none, of the rows
    that replaced the clones' factors.
    """
    t0 = time.perf_counter()
    clones = [int(c) for c in clones]
    gone = [int(k) for k in gone]
    with smoother.transaction():
        st = smoother.state
        cset, gset = set(clones), set(gone)
        touch = smoother.factors_touching(clones)
        keys_R: list[int] = []
        seen = set(cset)
        for gid, mask in touch["groups"].items():
            if mask.any():
                for k in np.unique(smoother.groups[gid].keys[mask]).tolist():
                    if k not in seen:
                        seen.add(k)
                        keys_R.append(k)
        for i in touch["priors"]:
            for k in smoother.priors[i].keys:
                if k not in seen:
                    seen.add(k)
                    keys_R.append(k)
        # first estimates as KEEP records them (its Markov blanket, before the rows are evaluated);
        # the landmarks KEEP marginalizes with the clones get none
        new_fe = []
        if smoother.fej:
            for k in keys_R:
                if k not in gset and st.kind(k) in FEJ_KINDS and st.record_first_estimate(k):
                    new_fe.append(k)
        d_of = {c: _new_retired_key(smoother) for c in clones}
        rows: dict[int, list] = {}      # residual dim -> [(keys, b, Jd, Jp, p_hat)]
        priors: list[LinearPrior] = []
        values = {}

        def _value(k):
            if k not in values:
                values[k] = np.zeros(6) if k in d_of.values() else st.value(k)
            return values[k]

        for gid, mask in touch["groups"].items():
            if not mask.any():
                continue
            sub = smoother.groups[gid].select(mask)
            e, H = sub.evaluate(st, smoother.fej)
            vc = _vision_columns(sub.kernel)
            if vc is not None:
                pc, lc = vc
                keys = np.stack([np.fromiter((d_of[int(k)] for k in sub.keys[:, pc]), np.int64, len(sub)),
                                 sub.keys[:, lc]], axis=1)
                p_hat = np.stack([st.value(int(k)) for k in sub.keys[:, lc]])
                rows.setdefault(e.shape[1], []).append((keys, e, H[pc], H[lc], p_hat))
                continue
            dims = [KIND_DIM[kind] for kind in sub.kernel.key_types]
            for n in range(len(sub)):
                ks = tuple(d_of.get(int(k), int(k)) for k in sub.keys[n])
                priors.append(LinearPrior(ks, tuple(dims), np.hstack([h[n] for h in H]), e[n].copy(),
                                          {k: _value(k) for k in ks}))
        for i in touch["priors"]:
            pr = smoother.priors[i]
            ks = tuple(d_of.get(k, k) for k in pr.keys)
            priors.append(LinearPrior(ks, pr.dims, pr.A, prior_error(pr, st), {k: _value(k) for k in ks}))
        # the clones leave (as marginalized keys), their rows come back on the retired vectors
        carr = np.asarray(clones, np.int64)
        smoother.remove_factors(lambda K: np.isin(K, carr).any(axis=1))
        drop = set(touch["priors"])
        smoother.priors = [p for i, p in enumerate(smoother.priors) if i not in drop]
        st.remove(clones)
        smoother.marginalized.update(clones)
        for g in smoother.groups.values():
            g._slots = None
        smoother._changed()
        for d in d_of.values():
            smoother.insert(d, np.zeros(6))
        for m, parts in rows.items():
            keys = np.concatenate([p[0] for p in parts])
            meas = {"b": np.concatenate([p[1] for p in parts]), "Jd": np.concatenate([p[2] for p in parts]),
                    "Jp": np.concatenate([p[3] for p in parts]), "p_hat": np.concatenate([p[4] for p in parts])}
            smoother.add_factors(linear_row_kernel(m), keys, meas, 1.0)
        for pr in priors:
            smoother.add_prior(pr)
        # rows now carrying the clones' information: their linear rows and priors, or the prior they fold into
        prior_rows = sum(len(p[1]) * m for m, parts in rows.items() for p in parts) + sum(len(p.b) for p in priors)
        # eliminate what KEEP eliminates (the landmarks no remaining pose observes), then every retired
        # vector left without rows (it is then only in priors)
        if gone:
            prior_rows = eliminate_points(smoother, gone) or prior_rows
        linked: set[int] = set()
        for g in smoother.groups.values():
            if is_linear_row(g.kernel) and len(g):
                linked.update(np.unique(g.keys[:, 0]).tolist())
        done = sorted(retired_keys(smoother) - linked)
        keys_M = gone + done
        if done:
            prior_rows = smoother.marginalize(done).prior_rows or prior_rows
    return MarginalizationResult(tuple(clones + keys_M), tuple(k for k in keys_R if k not in gset), tuple(new_fe),
                                 prior_rows, (time.perf_counter() - t0) * 1e3)
