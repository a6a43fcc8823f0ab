"""Marginalization policies on :class:`fejgraph.engine.Smoother` (Chen et al. 2023, Sec. 3; DESIGN.md).

KEEP, DROP, MARG and CKLAM, their handling of degenerate landmarks and the fallback are those of
:mod:`fejgraph.policies`, by the same procedure (:func:`fejgraph.policies.apply_policy`) on this
core's operations (:data:`ENGINE_OPS`). A clone is a tuple of keys, pose first (VINS:
``(X(i), V(i), B(i))``; VO: ``(X(i),)``). Landmarks are the point keys of vision factors
(:mod:`fejgraph.landmarks`); dropping measurements removes their factors
(``Smoother.remove_factors``); a CKLAM duplicate is a new key at the landmark's estimate with
copies of its factors on the new key; a landmark's position information is
:func:`fejgraph.landmarks.landmark_information` at the current estimate.
"""
from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

from fejgraph.landmarks import (all_landmarks, discard_landmarks, duplicate_landmarks, landmark_information,
                                landmark_observers, new_duplicate_key, tied, vision_slots)
from fejgraph.policies import MAX_LANDMARK_SIGMA_M, Policy, PolicyOps, PolicySteps, apply_policy, under_constrained

__all__ = ["Policy", "PolicyMarginalization", "ENGINE_OPS", "marginalize_clones", "prune_weak_landmarks",
           "keep_marginalize", "weak_landmarks"]


@dataclass
class PolicyMarginalization(PolicySteps):
    """What :func:`marginalize_clones` did: the smoother's marginalization and the policy's steps around it."""

    keys_M: tuple
    keys_R: tuple
    new_first_estimates: tuple
    prior_slots: tuple                   #: slots of the new marginal factors
    wall_ms: float


def weak_landmarks(core, landmarks, max_sigma: float = MAX_LANDMARK_SIGMA_M, poses=None,
                   rank_rtol: float = 0.0) -> set[int]:
    """:func:`fejgraph.policies.under_constrained` of the landmarks' vision information (only factors on
    ``poses`` if given): smallest eigenvalue below ``1 / max_sigma^2`` or ``rank_rtol`` times the largest."""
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


ENGINE_OPS = PolicyOps(observers=landmark_observers, tied=_tied, weak=weak_landmarks, new_duplicate=_next_duplicate,
                       duplicate=duplicate_landmarks, remove_pairs=_remove_pairs, discard=discard_landmarks)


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
    plan = apply_policy(core, ENGINE_OPS, policy, clone_keys, max_landmark_sigma_m, tracking)
    res = plan.result
    return PolicyMarginalization(res.keys_M, res.keys_R, res.new_first_estimates, res.prior_slots,
                                 (time.perf_counter() - t0) * 1e3, policy=policy,
                                 landmarks_marginalized=plan.landmarks_marginalized,
                                 landmarks_discarded=plan.landmarks_discarded, duplicates=plan.duplicates,
                                 dropped_measurements=plan.dropped_measurements, fallback=plan.fallback)


def prune_weak_landmarks(core, max_landmark_sigma_m: float = MAX_LANDMARK_SIGMA_M, rank_rtol: float = 0.0) -> tuple:
    """Discard every landmark (not tied to a prior) whose position is under-constrained by its vision
    factors (the test of the module docstring; with ``rank_rtol`` > 0 also those whose information is
    numerically rank deficient, ``lambda_min < rank_rtol lambda_max``); returns the discarded keys.

    :func:`marginalize_clones` checks the landmarks it touches; this checks all of them, e.g. once per
    step, so that no degenerate landmark reaches a solve.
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
