"""Landmarks in a window of :class:`fejgraph.engine.Smoother`: observers, information, removal, copies.

A *vision factor* is one of GTSAM's camera factors on a (pose, point) pair, pose key first,
point key second: ``GenericProjectionFactor*`` and ``GenericStereoFactor3D``
(:data:`VISION_FACTORS`). A *landmark* is the point key of a vision factor. Everything here
reads the smoother's slot bookkeeping (``key_slots``, ``slot_keys``) and its factors; numbers
come from GTSAM's own linearization.

- :func:`landmark_observers`: for each landmark a set of poses sees, every pose that sees it;
- :func:`landmark_information`: the 3x3 information ``sum_f A_f,p^T A_f,p`` of each landmark's
  position from its whitened vision factors at the current estimate (robust factors with
  GTSAM's weight there), i.e. its information were the poses known;
- :func:`tied`: a landmark on some factor that is not a vision factor (a marginal prior);
- :func:`discard_landmarks`: remove landmarks with all their factors, without marginalizing;
- :func:`duplicate_landmarks`: a copy of a landmark under a new key, at the same estimate,
  with copies of its vision factors from given poses (CKLAM, Chen et al. Sec. 3.4).
"""
from __future__ import annotations

import gtsam
import numpy as np

__all__ = ["VISION_FACTORS", "DUPLICATE_SYMBOL", "is_vision", "landmark_observers", "landmarks_of",
           "all_landmarks", "vision_slots", "landmark_information", "tied", "discard_landmarks", "duplicate_landmarks",
           "new_duplicate_key"]

VISION_FACTORS = tuple(getattr(gtsam, n) for n in (
    "GenericProjectionFactorCal3_S2", "GenericProjectionFactorCal3DS2", "GenericProjectionFactorCal3Fisheye",
    "GenericProjectionFactorCal3Unified", "GenericStereoFactor3D") if hasattr(gtsam, n))
#: Symbol character of CKLAM's duplicate landmarks (``d0, d1, ...`` per smoother).
DUPLICATE_SYMBOL = "d"


def is_vision(core, slot: int) -> bool:
    return isinstance(core.factors[slot], VISION_FACTORS)


def vision_slots(core, key: int):
    """``(slot, pose, landmark)`` of every vision factor on ``key`` (a pose or a landmark)."""
    factors, slot_keys = core.factors, core.slot_keys
    for i in core.key_slots.get(int(key), ()):
        if isinstance(factors[i], VISION_FACTORS):
            p, lm = slot_keys[i]
            yield i, p, lm


def landmark_observers(core, poses) -> dict[int, set[int]]:
    """For every landmark seen by one of ``poses``: the set of all poses that observe it."""
    seen = {lm for p in poses for _, _, lm in vision_slots(core, p)}
    return {lm: {p for _, p, _ in vision_slots(core, lm)} for lm in sorted(seen)}


def landmarks_of(core, poses) -> set[int]:
    """Landmarks that share a vision factor with any of ``poses``."""
    return {lm for p in poses for _, _, lm in vision_slots(core, p)}


def all_landmarks(core) -> list[int]:
    """Every landmark in the window (sorted)."""
    out = set()
    for f, keys in zip(core.factors, core.slot_keys):
        if isinstance(f, VISION_FACTORS):
            out.add(keys[1])
    return sorted(out)


def tied(core, key: int) -> bool:
    """``key`` is on a factor that is not a vision factor (a marginal prior, say): never discarded."""
    return any(not isinstance(core.factors[i], VISION_FACTORS) for i in core.key_slots.get(int(key), ()))


def landmark_information(core, landmarks, poses=None) -> dict[int, np.ndarray]:
    """3x3 information ``sum A_p^T A_p`` of each landmark from its whitened vision factors, linearized by
    GTSAM at the current estimate (only those from ``poses``, if given). One linearization of those factors,
    one sparse Jacobian, blocks summed in numpy."""
    lms = sorted({int(k) for k in landmarks})
    if not lms:
        return {}
    pset = None if poses is None else {int(p) for p in poses}
    graph = gtsam.NonlinearFactorGraph()
    keys = set(lms)
    for lm in lms:
        for i, p, _ in vision_slots(core, lm):
            if pset is None or p in pset:
                graph.add(core.factors[i])
                keys.add(p)
    out = {lm: np.zeros((3, 3)) for lm in lms}
    if not graph.size():
        return out
    lin = graph.linearize(core.values)
    order = sorted(keys & {int(k) for k in lin.keyVector()})
    dims = [core.dims[k] for k in order]
    offs = np.cumsum([0] + dims)
    # columns of the landmarks: landmark index and component (-1: a pose column)
    col_lm = np.full(int(offs[-1]) + 1, -1, np.int64)
    col_c = np.zeros(int(offs[-1]) + 1, np.int64)
    index = {lm: n for n, lm in enumerate(lms)}
    for k, o, d in zip(order, offs[:-1], dims):
        n = index.get(k)
        if n is not None:
            col_lm[o:o + d] = n
            col_c[o:o + d] = np.arange(d)
    S = lin.sparseJacobian_()
    i, j, s = S[0].astype(np.int64) - 1, S[1].astype(np.int64) - 1, S[2]
    sel = col_lm[j] >= 0
    i, j, s = i[sel], j[sel], s[sel]
    if not len(i):
        return out
    rows = int(i.max()) + 1
    M = np.zeros((rows, 3))
    M[i, col_c[j]] = s
    row_lm = np.zeros(rows, np.int64)
    row_lm[i] = col_lm[j]
    outer = (M[:, :, None] * M[:, None, :]).reshape(rows, 9)
    acc = np.bincount((row_lm[:, None] * 9 + np.arange(9)).ravel(), outer.ravel(),
                      minlength=9 * len(lms)).reshape(-1, 3, 3)
    return dict(zip(lms, acc))


def discard_landmarks(core, landmarks) -> int:
    """Remove ``landmarks`` and every factor on them without marginalizing; returns the factors removed.
    They count as marginalized (a later observation must start a new landmark). Raises ``ValueError``
    for a landmark tied to a factor other than a vision factor."""
    keys = sorted({int(k) for k in landmarks})
    if not keys:
        return 0
    bad = [k for k in keys if tied(core, k)]
    if bad:
        raise ValueError(f"cannot discard landmarks tied to a prior or another non-vision factor: {bad}")
    return len(core.discard(keys))


def new_duplicate_key(core, counter: list) -> int:
    """The next unused duplicate key ``d<n>``; ``counter`` is a one-element list the caller keeps (it only
    moves on: a key handed out is never handed out again)."""
    while True:
        key = int(gtsam.Symbol(DUPLICATE_SYMBOL, counter[0]).key())
        counter[0] += 1
        if not core.exists(key) and key not in core.marginalized:
            return key


def duplicate_landmarks(core, poses, pairs) -> int:
    """For every ``(landmark, duplicate)`` of ``pairs``: insert ``duplicate`` at the landmark's estimate
    with copies (``rekey``) of the landmark's vision factors from ``poses``; returns the factors copied."""
    if not pairs:
        return 0
    pset = {int(p) for p in poses}
    vals = gtsam.Values()
    for lm, dup in pairs:
        vals.insert(int(dup), core.values.atPoint3(int(lm)))
    copies = []
    for lm, dup in pairs:
        for i, p, _ in sorted(vision_slots(core, lm)):
            if p in pset:
                copies.append(core.factors[i].rekey([p, int(dup)]))
    core.insert(vals)
    core.add_factors(copies)
    return len(copies)
