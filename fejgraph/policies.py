"""Marginalization policies (Chen et al. Sec. 3; DESIGN.md "Marginalization policies").

A policy turns "marginalize these clones" into smoother operations. Landmarks are
recognized as the Point3 keys that share a measurement factor with a clone.
"""
from __future__ import annotations

from enum import Enum

import numpy as np

from fejgraph.smoother import MarginalizationResult, SlidingWindowSmoother
from fejgraph.state import POINT


class Policy(Enum):
    KEEP = "keep"
    DROP = "drop"
    MARG = "marg"
    CKLAM = "cklam"

    @classmethod
    def parse(cls, name: str) -> "Policy":
        try:
            return cls(name.strip().lower())
        except ValueError:
            raise ValueError(f"unknown policy {name!r}; choose from {', '.join(p.value for p in cls)}") from None


def _observers(smoother: SlidingWindowSmoother, landmarks: set[int]) -> dict[int, set[int]]:
    """For each landmark, the non-landmark keys that share a kernel factor with it."""
    obs: dict[int, set[int]] = {lm: set() for lm in landmarks}
    lm_arr = np.fromiter(landmarks, np.int64, len(landmarks))
    for g in smoother.groups.values():
        if not len(g) or g.keys.shape[1] < 2:
            continue
        for col, kind in enumerate(g.kernel.key_types):
            if kind != POINT:
                continue
            hit = np.isin(g.keys[:, col], lm_arr)
            if not hit.any():
                continue
            other = [c for c in range(g.keys.shape[1]) if c != col]
            for row in np.nonzero(hit)[0]:
                obs[int(g.keys[row, col])].update(int(g.keys[row, c]) for c in other)
    return obs


def landmarks_of(smoother: SlidingWindowSmoother, clones) -> set[int]:
    """Point3 keys that share a kernel factor with any of ``clones``."""
    return {k for k in smoother.neighbors(clones) if smoother.state.kind(k) == POINT and k not in set(clones)}


def keep_marginalize(smoother: SlidingWindowSmoother, clones, clone_keys_active=None) -> MarginalizationResult:
    """KEEP: marginalize ``clones`` and the landmarks no remaining clone observes; other landmarks stay.

    The prior then connects to the landmarks the clones saw (Chen et al. Fig. 3;
    the Dong-Si & Mourikis sliding window).
    """
    clones = [int(c) for c in clones]
    cset = set(clones)
    lms = landmarks_of(smoother, clones)
    obs = _observers(smoother, lms)
    gone = [lm for lm in sorted(lms) if not (obs[lm] - cset)]
    return smoother.marginalize(clones + gone)
