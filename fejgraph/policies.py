"""Marginalization policies (Chen et al. 2023, Sec. 3; DESIGN.md "Marginalization policies").

A policy turns "marginalize these clones" into smoother operations. A clone is a tuple of
keys, pose first (VINS: ``(X(i), V(i), B(i))``; VO: ``(X(i),)``). Landmarks are the Point3
keys that share a *vision* factor (a kernel with one Pose3 and one Point3 column) with a
clone's pose; velocities, also 3-vectors, only meet poses in IMU factors and never count.

With ``x_M`` the clones to marginalize and ``F`` the landmarks their poses observe:

- **KEEP** (Fig. 3): marginalize ``x_M`` and the landmarks of ``F`` no remaining clone
  observes; the others stay, so the prior reaches them (they get first estimates, FEJ).
- **DROP** (Fig. 4): drop the measurements between ``x_M`` and the landmarks of ``F`` that
  remain, then marginalize ``x_M`` with the landmarks of ``F`` that do not (with their other
  measurements): a landmark remains when some remaining clone observes it and, if the caller
  names the newest frame (``tracking``), that frame observes it too; one whose track has
  ended leaves the state, as one seen only by (two or more) clones of ``x_M`` does
  (DESIGN.md). The prior reaches the next clone (through the IMU factor) and the remaining
  clones that saw an ended track, never a landmark. A landmark left with one measurement is
  discarded, so with one clone DROP equals CKLAM for any camera.
- **MARG** (Fig. 5): marginalize ``F`` with ``x_M``; the prior reaches every remaining clone
  that observed ``F``. The marginalized landmark keys are returned: later observations of
  those features must start a new landmark.
- **CKLAM** (Fig. 6): each landmark seen by two or more clones of ``x_M`` is duplicated under
  a new key with exactly those measurements, and the duplicate is marginalized with ``x_M``
  (when the landmark does not remain, as under DROP, the landmark itself is marginalized with
  all its measurements: the same thing without a copy; so is an ended track seen by one clone
  of ``x_M``); the other ``x_M``-landmark measurements are dropped. The prior stays on the
  next clone (and the clones of ended tracks). With one clone nothing is duplicated and CKLAM
  is DROP, operation for operation.

Degeneracies are handled, not raised: a landmark left without measurements after dropping
is discarded (removed without marginalization); so is any landmark about to be marginalized,
duplicated or kept whose position is under-constrained by its vision factors, i.e. whose
3x3 information ``sum H_p^T W^T W H_p`` (at the current estimate) has a smallest eigenvalue
below ``1 / max_landmark_sigma_m^2`` (one observation left, or no parallax, as when the
platform rests). Landmarks tied to a marginal prior are never discarded (the prior
constrains them). Should the elimination still find ``x_M`` under-constrained, the landmarks
of ``x_M`` are discarded and the clones marginalized alone (``fallback=True``).
"""
from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, fields
from enum import Enum

import gtsam
import numpy as np

from fejgraph.errors import UnderconstrainedError
from fejgraph.keep_sparse import enabled as _sparse_keep_enabled, is_linear_row, retire_and_marginalize
from fejgraph.keep_sparse import supports as _sparse_keep_applies
from fejgraph.smoother import MarginalizationResult, SlidingWindowSmoother
from fejgraph.state import POINT, POSE

__all__ = ["Policy", "PolicySteps", "PolicyMarginalization", "PolicyOps", "under_constrained", "PolicyPlan", "apply_policy", "KERNEL_OPS",
           "marginalize_clones", "prune_weak_landmarks", "keep_marginalize", "landmarks_of",
           "landmark_observers", "landmark_information", "discard_landmarks", "DUPLICATE_SYMBOL"]

#: Symbol character of CKLAM's duplicate landmarks (``d0, d1, ...`` per smoother).
DUPLICATE_SYMBOL = "d"
#: Default cap on a landmark's worst-direction standard deviation [m] (see the module docstring).
MAX_LANDMARK_SIGMA_M = 5.0


class Policy(Enum):
    KEEP = "keep"
    DROP = "drop"
    MARG = "marg"
    CKLAM = "cklam"

    @classmethod
    def parse(cls, name: "str | Policy") -> "Policy":
        if isinstance(name, cls):
            return name
        try:
            return cls(name.strip().lower())
        except ValueError:
            raise ValueError(f"unknown policy {name!r}; choose from {', '.join(p.value for p in cls)}") from None


@dataclass(kw_only=True)
class PolicySteps:
    """What a policy did around the core's marginalization (either core's result type adds these)."""

    policy: Policy = Policy.KEEP
    landmarks_marginalized: tuple = ()   #: landmark keys that left the state by marginalization
    landmarks_discarded: tuple = ()      #: landmark keys removed without marginalization (degenerate)
    duplicates: tuple = ()               #: CKLAM: (landmark, duplicate) key pairs marginalized as copies
    dropped_measurements: int = 0        #: vision factors removed without marginalization
    fallback: bool = False               #: the elimination failed once; x_M's landmarks were discarded

    @property
    def landmarks_removed(self) -> tuple:
        """Every landmark key that left the state: later observations must start a new landmark."""
        return tuple(self.landmarks_marginalized) + tuple(self.landmarks_discarded)


@dataclass
class PolicyMarginalization(MarginalizationResult, PolicySteps):
    """The smoother's :class:`MarginalizationResult` plus what the policy did around it."""


# ---------------------------------------------------------------------------- vision bookkeeping

def _vision_groups(smoother: SlidingWindowSmoother):
    """``(group, pose column, point column)`` of every kernel group with one Pose3 and one Point3 key."""
    for g in smoother.groups.values():
        kt = tuple(g.kernel.key_types)
        if len(g) and kt.count(POSE) == 1 and kt.count(POINT) == 1:
            yield g, kt.index(POSE), kt.index(POINT)


def landmark_observers(smoother: SlidingWindowSmoother, poses) -> dict[int, set[int]]:
    """For every landmark seen by one of ``poses``: the set of all poses that observe it."""
    parr = np.fromiter((int(p) for p in poses), np.int64)
    seen: set[int] = set()
    for g, pc, lc in _vision_groups(smoother):
        seen.update(np.unique(g.keys[np.isin(g.keys[:, pc], parr), lc]).tolist())
    out: dict[int, set[int]] = {lm: set() for lm in seen}
    if not seen:
        return out
    larr = np.fromiter(seen, np.int64)
    for g, pc, lc in _vision_groups(smoother):
        rows = np.isin(g.keys[:, lc], larr)
        for lm, p in g.keys[rows][:, [lc, pc]].tolist():
            out[lm].add(p)
    return out


def landmarks_of(smoother: SlidingWindowSmoother, clones) -> set[int]:
    """Landmarks (Point3 keys) that share a vision factor with any of the pose keys ``clones``."""
    return set(landmark_observers(smoother, clones))


def landmark_information(smoother: SlidingWindowSmoother, landmarks, poses=None) -> dict[int, np.ndarray]:
    """3x3 information ``sum H_p^T H_p`` of each landmark from its whitened vision factors at the
    current estimate (only factors whose pose is in ``poses``, if given)."""
    lms = sorted(int(k) for k in landmarks)
    if not lms:
        return {}
    total = np.zeros((len(lms), 3, 3))
    larr = np.asarray(lms, np.int64)
    parr = None if poses is None else np.fromiter((int(p) for p in poses), np.int64)
    for g, pc, lc in _vision_groups(smoother):
        mask = np.isin(g.keys[:, lc], larr)
        if parr is not None:
            mask &= np.isin(g.keys[:, pc], parr)
        if not mask.any():
            continue
        sub = g if mask.all() else g.select(mask)  # the same rows, without a copy
        if sub.robust is None and lc == 1 and hasattr(sub.kernel, "point_jacobian"):  # camera kernel: point Jacobian only
            Hp = sub.sqrt_info @ sub.kernel.point_jacobian(sub.values(smoother.state))
        else:
            _, H = sub.evaluate(smoother.state, False)
            Hp = H[lc]
        info = np.swapaxes(Hp, 1, 2) @ Hp
        idx = np.searchsorted(larr, sub.keys[:, lc])
        # per landmark, the sum of its factors' blocks in factor order (as np.add.at, by one bincount)
        acc = np.bincount((idx[:, None] * 9 + np.arange(9)).ravel(), info.reshape(-1),
                          minlength=9 * len(lms)).reshape(-1, 3, 3)
        total += acc
    return dict(zip(lms, total))


def under_constrained(info: dict, max_sigma: float, rank_rtol: float = 0.0) -> set[int]:
    """The landmarks of ``info`` (landmark -> 3x3 information) whose smallest eigenvalue lies below
    ``1 / max_sigma^2`` (or below ``rank_rtol`` times the largest: numerically rank deficient)."""
    if not info:
        return set()
    thr = 1.0 / max_sigma**2
    w = np.linalg.eigvalsh(np.stack(list(info.values())))  # one batched call (same LAPACK routine per matrix)
    return {lm for lm, lo, hi in zip(info, w[:, 0], w[:, -1]) if lo < thr or lo < rank_rtol * hi}


def _weak(smoother, landmarks, max_sigma: float, poses=None, rank_rtol: float = 0.0) -> set[int]:
    """:func:`under_constrained` of the landmarks' vision information (only factors on ``poses`` if given)."""
    return under_constrained(landmark_information(smoother, landmarks, poses), max_sigma, rank_rtol)


def _prior_keys(smoother: SlidingWindowSmoother) -> set[int]:
    """Keys of marginal priors, native factors and retired rows (:mod:`fejgraph.keep_sparse`)."""
    rows = {int(k) for g in smoother.groups.values() if is_linear_row(g.kernel) for k in np.unique(g.keys)}
    return {k for p in smoother.priors for k in p.keys} | {k for _, ks in smoother.native for k in ks} | rows


_dup_counters: "weakref.WeakKeyDictionary[SlidingWindowSmoother, int]" = weakref.WeakKeyDictionary()


def _new_duplicate_key(smoother: SlidingWindowSmoother) -> int:
    """The next unused duplicate key (the per-smoother counter only moves on: a key handed out and
    not yet inserted is never handed out again)."""
    n = _dup_counters.get(smoother, 0)
    while True:
        key = int(gtsam.Symbol(DUPLICATE_SYMBOL, n).key())
        n += 1
        if not smoother.exists(key) and key not in smoother.marginalized:
            _dup_counters[smoother] = n
            return key


def _remove_pairs(smoother, poses, landmarks) -> int:
    """Drop the kernel factors that touch both one of ``poses`` and one of ``landmarks``; returns how many."""
    if not len(poses) or not len(landmarks):
        return 0
    parr = np.fromiter((int(p) for p in poses), np.int64)
    larr = np.fromiter((int(k) for k in landmarks), np.int64)
    return smoother.remove_factors(lambda K: np.isin(K, parr).any(axis=1) & np.isin(K, larr).any(axis=1))


def discard_landmarks(smoother: SlidingWindowSmoother, landmarks) -> int:
    """Remove landmarks and their vision factors without marginalizing them; returns factors removed.

    Uses ``smoother.discard(keys)`` when the smoother offers one; otherwise removes the keys
    from its state directly (they are then treated as marginalized: they cannot come back).
    """
    keys = sorted({int(k) for k in landmarks})
    if not keys:
        return 0
    tied = set(keys) & _prior_keys(smoother)
    if tied:
        raise ValueError(f"cannot discard landmarks tied to a prior or native factor: {sorted(tied)}")
    arr = np.asarray(keys, np.int64)
    n = smoother.remove_factors(lambda K: np.isin(K, arr).any(axis=1))
    discard = getattr(smoother, "discard", None)
    if callable(discard):
        discard(keys)
    else:
        smoother.state.remove(keys)
        smoother.marginalized.update(keys)
        for g in smoother.groups.values():
            g._slots = None
        smoother._changed()
    return n


def _duplicate_all(smoother, poses, pairs) -> int:
    """For every ``(landmark, duplicate)`` of ``pairs``: insert the duplicate at the landmark's estimate
    with copies of the landmark's vision factors from ``poses``; returns how many factors were copied.

    One pass over the factors, and the same result as duplicating the pairs one after the other:
    the duplicates are inserted in order (so they get the same slots), and each vision group
    receives in one batch the copies of its rows landmark by landmark in ``pairs`` order (each
    landmark's rows in the group's order), i.e. the rows one-by-one copies would append.
    """
    if not pairs:
        return 0
    for lm, dup in pairs:
        smoother.insert(dup, smoother.estimate(lm))
    parr = np.fromiter((int(p) for p in poses), np.int64)
    lms = np.asarray([lm for lm, _ in pairs], np.int64)
    dups = np.asarray([d for _, d in pairs], np.int64)
    index = {int(lm): i for i, lm in enumerate(lms)}
    n = 0
    for g, pc, lc in list(_vision_groups(smoother)):
        rows = np.nonzero(np.isin(g.keys[:, pc], parr) & np.isin(g.keys[:, lc], lms))[0]
        if not len(rows):
            continue
        pair = np.fromiter((index[k] for k in g.keys[rows, lc].tolist()), np.int64, count=len(rows))
        order = np.argsort(pair, kind="stable")  # pair by pair, each pair's rows in the group's order
        sub = g.select(rows[order])
        keys = sub.keys.copy()
        keys[:, lc] = dups[pair[order]]
        smoother.add_factors(g.kernel, keys, sub.meas, sub.sqrt_info, robust=getattr(g, "robust", None))
        n += len(keys)
    return n


# ---------------------------------------------------------------------------- policies

@dataclass(frozen=True)
class PolicyOps:
    """The operations a policy needs from one estimator core (the same decisions on either core):
    ``observers(core, poses)`` (landmark -> observing poses), ``tied(core, landmarks)`` (those tied
    to a marginal prior or native factor: never discarded), ``weak(core, landmarks, max_sigma,
    poses=None)`` (under-constrained ones), ``new_duplicate(core)`` (an unused key),
    ``duplicate(core, poses, pairs)`` (CKLAM's copies; returns factors copied),
    ``remove_pairs(core, poses, landmarks)`` and ``discard(core, landmarks)`` (return factors removed)."""

    observers: object
    tied: object
    weak: object
    new_duplicate: object
    duplicate: object
    remove_pairs: object
    discard: object


@dataclass
class PolicyPlan:
    """What :func:`apply_policy` did besides the core's marginalization ``result``."""

    result: object
    landmarks_marginalized: tuple
    landmarks_discarded: tuple
    duplicates: tuple
    dropped_measurements: int
    fallback: bool


def apply_policy(core, ops: PolicyOps, policy: Policy, clone_keys, max_landmark_sigma_m: float,
                 tracking=None) -> PolicyPlan:
    """The policy's steps (module docstring) on ``core`` through ``ops``, then ``core.marginalize``."""
    clones = [tuple(int(k) for k in c) for c in clone_keys]
    flat = [k for c in clones for k in c]
    poses = [c[0] for c in clones]
    pset = set(poses)
    obs = ops.observers(core, poses)
    lms = sorted(obs)
    tied = ops.tied(core, lms)
    tset = None if tracking is None else {int(p) for p in tracking}
    ended = set() if tset is None else {lm for lm in lms if not obs[lm] & tset}
    marg: list[int] = []
    discard: set[int] = set()
    dups: list[tuple[int, int]] = []
    dropped = moved = 0

    if policy in (Policy.KEEP, Policy.MARG):
        leaving = lms if policy is Policy.MARG else [lm for lm in lms if obs[lm] <= pset]
        discard = ops.weak(core, [lm for lm in leaving if lm not in tied], max_landmark_sigma_m)
        marg = [lm for lm in leaving if lm not in discard]
    else:  # DROP and CKLAM share one code path: with one clone CKLAM duplicates nothing
        if policy is Policy.CKLAM:
            multi = [lm for lm in lms if len(obs[lm] & pset) >= 2]
            weak = ops.weak(core, multi, max_landmark_sigma_m, poses=pset)
            for lm in multi:
                if lm in weak:
                    continue
                if (obs[lm] <= pset or lm in ended) and lm not in tied:
                    marg.append(lm)  # nothing remains: marginalize the landmark itself
                else:
                    dups.append((lm, ops.new_duplicate(core)))
            moved += ops.duplicate(core, pset, dups)
        if policy is Policy.DROP:
            # a feature seen only by the leaving clones, or whose track has ended, does not remain:
            # it is marginalized with them (DESIGN.md), unless its measurements leave it under-constrained
            only = [lm for lm in lms if (obs[lm] <= pset or lm in ended) and len(obs[lm]) >= 2 and lm not in tied]
            weak = ops.weak(core, only, max_landmark_sigma_m)
            marg += [lm for lm in only if lm not in weak]
        if policy is Policy.CKLAM and ended:
            # an ended track does not remain: marginalized itself with all its measurements
            done = set(marg) | {lm for lm, _ in dups}
            cand = [lm for lm in sorted(ended) if lm not in done and len(obs[lm]) >= 2 and lm not in tied]
            weak = ops.weak(core, cand, max_landmark_sigma_m)
            marg += [lm for lm in cand if lm not in weak]
        mset = set(marg)
        rest = [lm for lm in lms if lm not in mset]
        dropped = ops.remove_pairs(core, poses, rest) - moved  # the duplicated ones were moved, not dropped
        orphans = [lm for lm in rest if obs[lm] <= pset]
        marg += [lm for lm in orphans if lm in tied]
        discard = {lm for lm in orphans if lm not in tied}
        survivors = [lm for lm in rest if not obs[lm] <= pset and lm not in tied]
        discard |= ops.weak(core, survivors, max_landmark_sigma_m)
    dropped += ops.discard(core, discard)
    dup_keys = [d for _, d in dups]
    fallback = False
    try:
        res = core.marginalize(flat + dup_keys + marg)
    except UnderconstrainedError:
        fallback = True
        extra = [k for k in dup_keys + marg if k not in tied]
        dropped += ops.discard(core, extra)
        discard |= {k for k in marg if k not in tied}
        marg = [k for k in marg if k in tied]
        dups = []
        res = core.marginalize(flat + marg)
    return PolicyPlan(res, tuple(marg), tuple(sorted(discard)), tuple(dups), int(dropped), fallback)


def _tied(smoother, landmarks) -> set[int]:
    keys = _prior_keys(smoother)
    return {lm for lm in landmarks if lm in keys}


KERNEL_OPS = PolicyOps(observers=landmark_observers, tied=_tied, weak=_weak, new_duplicate=_new_duplicate_key,
                       duplicate=_duplicate_all, remove_pairs=_remove_pairs, discard=discard_landmarks)


def marginalize_clones(smoother: SlidingWindowSmoother, policy, clone_keys,
                       max_landmark_sigma_m: float = MAX_LANDMARK_SIGMA_M, tracking=None) -> PolicyMarginalization:
    """Marginalize the clones ``clone_keys`` (tuples of keys, pose first) under ``policy``.

    ``tracking``: pose keys of the newest frame(s); under DROP and CKLAM a landmark none of them
    observes has ended its track and does not remain (module docstring). None: every landmark
    some remaining clone observes remains.

    Returns a :class:`PolicyMarginalization`; ``landmarks_removed`` lists the landmark keys
    that left the state (the front end starts a new landmark for their next observation).
    """
    t0 = time.perf_counter()
    policy = Policy.parse(policy)
    plan = apply_policy(smoother, KERNEL_OPS, policy, clone_keys, max_landmark_sigma_m, tracking)
    base = {f.name: getattr(plan.result, f.name) for f in fields(MarginalizationResult)}
    base["wall_ms"] = (time.perf_counter() - t0) * 1e3
    return PolicyMarginalization(**base, policy=policy, landmarks_marginalized=plan.landmarks_marginalized,
                                 landmarks_discarded=plan.landmarks_discarded, duplicates=plan.duplicates,
                                 dropped_measurements=plan.dropped_measurements, fallback=plan.fallback)


def prune_weak_landmarks(smoother: SlidingWindowSmoother, max_landmark_sigma_m: float = MAX_LANDMARK_SIGMA_M,
                         rank_rtol: float = 0.0) -> tuple:
    """Discard every landmark (not tied to a prior) whose position is under-constrained by its
    vision factors (the test of the module docstring; with ``rank_rtol`` > 0 also those whose
    information is numerically rank deficient, ``lambda_min < rank_rtol lambda_max``); returns the
    discarded keys.

    :func:`marginalize_clones` checks the landmarks it touches; this checks all of them, e.g.
    once per step, so that no degenerate landmark reaches a solve (one whose parallax came
    from clones already gone, while the platform rests).
    """
    lms: set[int] = set()
    for g, _, lc in _vision_groups(smoother):
        lms.update(np.unique(g.keys[:, lc]).tolist())
    weak = _weak(smoother, sorted(lms - _prior_keys(smoother)), max_landmark_sigma_m, rank_rtol=rank_rtol)
    discard_landmarks(smoother, weak)
    return tuple(sorted(weak))


def keep_marginalize(smoother: SlidingWindowSmoother, clones, clone_keys_active=None,
                     sparse: bool | None = None) -> MarginalizationResult:
    """KEEP for pose-only clones (VO): marginalize ``clones`` and the landmarks no remaining clone
    observes; other landmarks stay, so the prior connects to them (Chen et al. Fig. 3; the
    Dong-Si & Mourikis sliding window). Unlike :func:`marginalize_clones` it discards nothing.

    ``sparse`` (FEJ and STANDARD; default: :func:`fejgraph.keep_sparse.enabled` for this smoother):
    the clones are retired rather than eliminated (:func:`fejgraph.keep_sparse.retire_and_marginalize`),
    the same marginal information with no dense prior over the landmarks; otherwise eliminated at
    once (a prior dense over every landmark they share with the window).
    """
    clones = [int(c) for c in clones]
    cset = set(clones)
    obs = landmark_observers(smoother, clones)
    gone = [lm for lm in sorted(obs) if obs[lm] <= cset]
    if (_sparse_keep_enabled(smoother) if sparse is None else sparse) and _sparse_keep_applies(smoother, clones):
        return retire_and_marginalize(smoother, clones, gone)
    return smoother.marginalize(clones + gone)
