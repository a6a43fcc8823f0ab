"""Marginalization policies (Chen et al. 2023, Sec. 3; DESIGN.md "Marginalization policies").

A policy turns "marginalize these clones" into operations on :class:`fejgraph.engine.Smoother`. A
clone is a tuple of keys, pose first (VINS: ``(X(i), V(i), B(i))``; VO: ``(X(i),)``). Landmarks are
the point keys of vision factors (:mod:`fejgraph.landmarks`); velocities, also 3-vectors, only meet
poses in IMU factors and never count. Dropping measurements removes their factors
(``Smoother.remove_factors``); a CKLAM duplicate is a new key at the landmark's estimate with copies
of its factors on the new key.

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
from dataclasses import dataclass
from enum import Enum

import numpy as np

from fejgraph.errors import UnderconstrainedError
from fejgraph.landmarks import (all_landmarks, discard_landmarks, duplicate_landmarks, landmark_information,
                                landmark_observers, new_duplicate_key, tied, vision_slots)

__all__ = ["Policy", "PolicySteps", "PolicyMarginalization", "MAX_LANDMARK_SIGMA_M", "under_constrained",
           "weak_landmarks", "marginalize_clones", "prune_weak_landmarks", "keep_marginalize"]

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
class PolicyMarginalization(PolicySteps):
    """What :func:`marginalize_clones` did: the smoother's marginalization and the policy's steps around it."""

    keys_M: tuple
    keys_R: tuple
    new_first_estimates: tuple
    prior_slots: tuple                   #: slots of the new marginal factors
    wall_ms: float


# ---------------------------------------------------------------------------- landmark tests

def under_constrained(info: dict, max_sigma: float, rank_rtol: float = 0.0) -> set[int]:
    """The landmarks of ``info`` (landmark -> 3x3 information) whose smallest eigenvalue lies below
    ``1 / max_sigma^2`` (or below ``rank_rtol`` times the largest: numerically rank deficient)."""
    if not info:
        return set()
    thr = 1.0 / max_sigma**2
    w = np.linalg.eigvalsh(np.stack(list(info.values())))  # one batched call (same LAPACK routine per matrix)
    return {lm for lm, lo, hi in zip(info, w[:, 0], w[:, -1]) if lo < thr or lo < rank_rtol * hi}


def weak_landmarks(core, landmarks, max_sigma: float = MAX_LANDMARK_SIGMA_M, poses=None,
                   rank_rtol: float = 0.0) -> set[int]:
    """:func:`under_constrained` of the landmarks' vision information (only factors on ``poses`` if
    given): smallest eigenvalue below ``1 / max_sigma^2`` or ``rank_rtol`` times the largest."""
    return under_constrained(landmark_information(core, landmarks, poses), max_sigma, rank_rtol)


_dup_counters: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _next_duplicate(core) -> int:
    counter = _dup_counters.setdefault(core, [0])
    return new_duplicate_key(core, counter)


def _remove_pairs(core, poses, landmarks) -> int:
    """Remove the vision factors between one of ``poses`` and one of ``landmarks``; returns how many."""
    lset = {int(k) for k in landmarks}
    if not lset:
        return 0
    return len(core.remove_factors([i for p in poses for i, _, lm in vision_slots(core, p) if lm in lset]))


def _tied(core, landmarks) -> set[int]:
    return {lm for lm in landmarks if tied(core, lm)}


# ---------------------------------------------------------------------------- policies

def _apply_policy(core, policy: Policy, clone_keys, max_landmark_sigma_m: float, tracking=None) -> tuple:
    """The policy's steps (module docstring) on ``core``, then ``core.marginalize``; returns the
    marginalization and ``(marginalized, discarded, duplicates, dropped, fallback)``."""
    clones = [tuple(int(k) for k in c) for c in clone_keys]
    flat = [k for c in clones for k in c]
    poses = [c[0] for c in clones]
    pset = set(poses)
    obs = landmark_observers(core, poses)
    lms = sorted(obs)
    tied = _tied(core, lms)
    tset = None if tracking is None else {int(p) for p in tracking}
    ended = set() if tset is None else {lm for lm in lms if not obs[lm] & tset}
    marg: list[int] = []
    discard: set[int] = set()
    dups: list[tuple[int, int]] = []
    dropped = moved = 0

    if policy in (Policy.KEEP, Policy.MARG):
        leaving = lms if policy is Policy.MARG else [lm for lm in lms if obs[lm] <= pset]
        discard = weak_landmarks(core, [lm for lm in leaving if lm not in tied], max_landmark_sigma_m)
        marg = [lm for lm in leaving if lm not in discard]
    else:  # DROP and CKLAM share one code path: with one clone CKLAM duplicates nothing
        if policy is Policy.CKLAM:
            multi = [lm for lm in lms if len(obs[lm] & pset) >= 2]
            weak = weak_landmarks(core, multi, max_landmark_sigma_m, poses=pset)
            for lm in multi:
                if lm in weak:
                    continue
                if (obs[lm] <= pset or lm in ended) and lm not in tied:
                    marg.append(lm)  # nothing remains: marginalize the landmark itself
                else:
                    dups.append((lm, _next_duplicate(core)))
            moved += duplicate_landmarks(core, pset, dups)
        if policy is Policy.DROP:
            # a feature seen only by the leaving clones, or whose track has ended, does not remain:
            # it is marginalized with them (DESIGN.md), unless its measurements leave it under-constrained
            only = [lm for lm in lms if (obs[lm] <= pset or lm in ended) and len(obs[lm]) >= 2 and lm not in tied]
            weak = weak_landmarks(core, only, max_landmark_sigma_m)
            marg += [lm for lm in only if lm not in weak]
        if policy is Policy.CKLAM and ended:
            # an ended track does not remain: marginalized itself with all its measurements
            done = set(marg) | {lm for lm, _ in dups}
            cand = [lm for lm in sorted(ended) if lm not in done and len(obs[lm]) >= 2 and lm not in tied]
            weak = weak_landmarks(core, cand, max_landmark_sigma_m)
            marg += [lm for lm in cand if lm not in weak]
        mset = set(marg)
        rest = [lm for lm in lms if lm not in mset]
        dropped = _remove_pairs(core, poses, rest) - moved  # the duplicated ones were moved, not dropped
        orphans = [lm for lm in rest if obs[lm] <= pset]
        marg += [lm for lm in orphans if lm in tied]
        discard = {lm for lm in orphans if lm not in tied}
        survivors = [lm for lm in rest if not obs[lm] <= pset and lm not in tied]
        discard |= weak_landmarks(core, survivors, max_landmark_sigma_m)
    dropped += discard_landmarks(core, discard)
    dup_keys = [d for _, d in dups]
    fallback = False
    try:
        res = core.marginalize(flat + dup_keys + marg)
    except UnderconstrainedError:
        fallback = True
        extra = [k for k in dup_keys + marg if k not in tied]
        dropped += discard_landmarks(core, extra)
        discard |= {k for k in marg if k not in tied}
        marg = [k for k in marg if k in tied]
        dups = []
        res = core.marginalize(flat + marg)
    return res, (tuple(marg), tuple(sorted(discard)), tuple(dups), int(dropped), fallback)


def marginalize_clones(core, policy, clone_keys,
                       max_landmark_sigma_m: float = MAX_LANDMARK_SIGMA_M, tracking=None) -> PolicyMarginalization:
    """Marginalize the clones ``clone_keys`` (tuples of keys, pose first) under ``policy`` (module docstring).

    ``tracking``: pose keys of the newest frame(s); under DROP and CKLAM a landmark none of them
    observes has ended its track and does not remain. None: every landmark some remaining clone
    observes remains.

    ``landmarks_removed`` of the result lists the landmark keys that left the state (the front end
    starts a new landmark for their next observation).
    """
    t0 = time.perf_counter()
    policy = Policy.parse(policy)
    res, (marg, discard, dups, dropped, fallback) = _apply_policy(core, policy, clone_keys, max_landmark_sigma_m,
                                                                 tracking)
    return PolicyMarginalization(res.keys_M, res.keys_R, res.new_first_estimates, res.prior_slots,
                                 (time.perf_counter() - t0) * 1e3, policy=policy, landmarks_marginalized=marg,
                                 landmarks_discarded=discard, duplicates=dups, dropped_measurements=dropped,
                                 fallback=fallback)


def prune_weak_landmarks(core, max_landmark_sigma_m: float = MAX_LANDMARK_SIGMA_M, rank_rtol: float = 0.0) -> tuple:
    """Discard every landmark (not tied to a prior) whose position is under-constrained by its vision
    factors (the test of the module docstring; with ``rank_rtol`` > 0 also those whose information is
    numerically rank deficient, ``lambda_min < rank_rtol lambda_max``); returns the discarded keys.

    :func:`marginalize_clones` checks the landmarks it touches; this checks all of them, e.g. once per
    step, so that no degenerate landmark reaches a solve (one whose parallax came from clones already
    gone, while the platform rests).
    """
    lms = [lm for lm in all_landmarks(core) if not tied(core, lm)]
    weak = weak_landmarks(core, lms, max_landmark_sigma_m, rank_rtol=rank_rtol)
    discard_landmarks(core, weak)
    return tuple(sorted(weak))


def keep_marginalize(core, clones):
    """KEEP for pose-only clones (VO): marginalize ``clones`` and the landmarks no remaining clone
    observes; other landmarks stay, so the prior connects to them (Chen et al. Fig. 3; the
    Dong-Si & Mourikis sliding window). Unlike :func:`marginalize_clones` it discards nothing.
    Returns the smoother's :class:`~fejgraph.engine.Marginalization`."""
    clones = [int(c) for c in clones]
    cset = set(clones)
    obs = landmark_observers(core, clones)
    gone = [lm for lm in sorted(obs) if obs[lm] <= cset]
    return core.marginalize(clones + gone)
