"""Definitions of FIXED (the paper's FE-VO) as VO back ends on :class:`fejgraph.engine.Smoother`.

Dong-Si & Mourikis (2012) call FE-VO "sliding-window VO with fixed estimates for the previous
states, similarly to [10]" (Sec. 5.1) and describe the methods it stands for as those that "simply
fix the values of the states that are removed from the state vector, using them to 'bootstrap' the
trajectory [9, 10, 17, 20]" (Sec. 1), less accurate than M-VO "because the estimates of the older
states are fixed and not updated" (Sec. 5.1). Three readings, each a ``definition``:

- ``"blanket"``: at each marginalization of ``x_M`` the states of ``x_R`` are frozen at their
  estimate (``dx = 0`` from then on) and the marginal prior is dropped (it would be constant):
  the frozen states carry no uncertainty. The core's :attr:`Variant.FIXED`.
- ``"blanket-prior"``: ``x_R`` frozen as above, but the marginal prior (made at ``x_R``'s
  frozen value, so one estimate per state, as FEJ) is kept as information: the frozen states'
  uncertainty stays in the reported covariance, only their values are not updated.
- ``"removed"``: ``x_M`` is not marginalized. Its states (the oldest pose, and the landmarks
  no other active pose observes) stay as constants at their last estimate and their
  measurements to active states stay in the cost (relinearized at the current estimate of the
  active states); no prior. A constant is dropped once no factor ties it to an active state.
  This is the sliding-window bundle adjustment of Engels, Stewenius & Nister ([9]) and the
  bootstrapping of Nister et al. ([10]): older poses held fixed, their observations kept.
"""
from __future__ import annotations

import gtsam
import numpy as np

from fejgraph.backends.vo import SmootherVoBackend
from fejgraph.engine.blas import blas_limit
from fejgraph.errors import UnderconstrainedError, key_name
from fejgraph.landmarks import landmark_observers
from fejgraph.validation import Choices
from fejgraph.variants import Variant

__all__ = ["FIXED_DEFINITIONS", "FixedBlanketPriorBackend", "FixedRemovedBackend", "fixed_backend", "retire"]

#: name -> one-line meaning (module docstring); ``.default``, ``.check(name)``
FIXED_DEFINITIONS = Choices("FIXED definition", {
    "blanket": "x_R frozen at marginalization, prior dropped (x_R carries no uncertainty)",
    "blanket-prior": "x_R frozen at marginalization, prior kept (x_R's uncertainty stays in the covariance)",
    "removed": "x_M held fixed instead of marginalized, its measurements kept (Engels et al. / Nister et al.)",
}, default="blanket")


class FixedBlanketPriorBackend(SmootherVoBackend):
    """FIXED, ``"blanket-prior"``: FEJ marginalization, then ``x_R`` frozen; covariance with ``x_R`` free."""

    def __init__(self, camera, mono: bool, window: int | None = 40, lm=None,
                 robust=None):
        super().__init__(Variant.FEJ, camera, mono, window, lm, robust)
        self.variant = Variant.FIXED

    def slide(self, k: int) -> None:
        if self.window is not None and len(self.poses) > self.window:
            core, pose = self.core, self.poses.pop(0)
            gone = [lm for lm, obs in landmark_observers(core, [pose]).items() if obs <= {pose}]
            core.thaw(gone)  # leaving states are marginalized, not conditioned on
            res = core.marginalize([pose] + gone)
            core.freeze(k for k in res.keys_R if core.exists(k))

    def covariance(self, key) -> np.ndarray:
        """Marginal covariance of ``key`` from the window's whole information, frozen states included
        (their prior and measurements at their frozen value: the uncertainty they keep)."""
        core = self.core
        with blas_limit(1):
            lin = core.linearize(gradient=False)
            try:
                C = np.asarray(gtsam.Marginals(lin, core.values).marginalCovariance(int(key)))
            except RuntimeError as exc:
                raise UnderconstrainedError(f"covariance of {key_name(key)}: {exc}", (int(key),)) from exc
        return 0.5 * (C + C.T)


def retire(core, poses) -> list[int]:
    """Hold ``poses`` and the landmarks no active (not frozen, not retiring) pose observes at their
    estimate (frozen); drop the factors among constants only and the constants left without factors.
    Returns the keys dropped."""
    poses = [int(p) for p in poses]
    out = set(poses)
    active = {k for k in core.keys() if k not in core.frozen} - out
    for lm, obs in landmark_observers(core, poses).items():
        if not obs & active:
            out.add(lm)
    core.freeze(out)
    const = [i for i in core.slots_touching(out) if all(k in core.frozen for k in core.slot_keys[i])]
    core.remove_factors(const)
    empty = sorted(k for k in core.frozen if not core.key_slots[k])
    core.discard(empty)
    return empty


class FixedRemovedBackend(SmootherVoBackend):
    """FIXED, ``"removed"``: the oldest pose is held fixed with its measurements (STANDARD Jacobians
    elsewhere: every Jacobian at the current estimate, the constants at their fixed value)."""

    def __init__(self, camera, mono: bool, window: int | None = 40, lm=None,
                 robust=None):
        super().__init__(Variant.STANDARD, camera, mono, window, lm, robust)
        self.variant = Variant.FIXED

    def slide(self, k: int) -> None:
        if self.window is not None and len(self.poses) > self.window:
            with self.core.transaction():
                retire(self.core, [self.poses.pop(0)])


def fixed_backend(definition: str, camera, mono: bool, window: int | None = 40):
    """The VO back end of FIXED under ``definition`` (:data:`FIXED_DEFINITIONS`)."""
    FIXED_DEFINITIONS.check(definition)
    if definition == "blanket":
        return SmootherVoBackend(Variant.FIXED, camera, mono, window)
    if definition == "blanket-prior":
        return FixedBlanketPriorBackend(camera, mono, window)
    return FixedRemovedBackend(camera, mono, window)
