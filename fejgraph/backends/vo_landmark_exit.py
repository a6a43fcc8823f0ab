"""When a landmark leaves the VO sliding window: three rules, as back ends on :class:`fejgraph.engine.Smoother`.

Dong-Si & Mourikis (2012, Sec. 5.1) keep "a sliding window containing the 40 latest camera poses
and the landmarks seen in these poses". Rules (``exit``), for FEJ and STANDARD alike:

- ``"last-observer"`` (the study's KEEP, :func:`fejgraph.policies.keep_marginalize`): the
  oldest pose is marginalized when the window is full; a landmark stays while any pose in the
  window observes it, so it leaves with its newest observer. Until then it lies in ``x_R``
  of the marginal prior, which reaches it from its older observers.
- ``"first-observer"`` (MARG): a landmark is marginalized with the first (oldest) pose that
  observed it; the prior reaches its other observers (poses) instead.
- ``"track-end"``: a landmark is marginalized as soon as its track ends (the newest pose does not
  observe it), whatever the age of its observers; the prior reaches all its observers, which
  are then near the front of the window and still being refined. The oldest pose leaves alone.

Later observations of a marginalized landmark are not used (the front end abandons the track).
"""
from __future__ import annotations

from fejgraph.backends.vo import SmootherVoBackend
from fejgraph.landmarks import all_landmarks, landmark_observers, landmarks_of
from fejgraph.validation import Choices
from fejgraph.variants import Variant

__all__ = ["LANDMARK_EXITS", "LandmarkExitBackend"]

#: name -> one-line meaning (module docstring); ``.default``, ``.check(name)``
LANDMARK_EXITS = Choices("landmark exit", {
    "last-observer": "a landmark leaves with its newest observer (KEEP; the paper's 'landmarks seen in these poses')",
    "first-observer": "a landmark is marginalized with its oldest observer (MARG)",
    "track-end": "a landmark is marginalized as soon as its track ends",
}, default="last-observer")


class LandmarkExitBackend(SmootherVoBackend):
    """FEJ or STANDARD on the engine core with the landmark-exit rule ``exit`` (module docstring)."""

    def __init__(self, variant: Variant, camera, mono: bool, window: int | None = 40, exit: str = "last-observer",
                 lm=None, robust=None):
        if variant not in (Variant.FEJ, Variant.STANDARD):
            raise ValueError(f"landmark exit rules apply to fej and standard, not {variant.value}")
        super().__init__(variant, camera, mono, window, lm, robust)
        self.exit = LANDMARK_EXITS.check(exit)

    def slide(self, k: int) -> None:
        core = self.core
        if self.exit == "track-end" and self.window is not None:
            seen = landmarks_of(core, [self.poses[-1]])
            ended = [lm for lm in all_landmarks(core) if lm not in seen]
            if ended:
                core.marginalize(ended)
        if self.window is None or len(self.poses) <= self.window:
            return
        pose = self.poses.pop(0)
        obs = landmark_observers(core, [pose])
        if self.exit == "first-observer":
            gone = sorted(obs)
        else:
            gone = [lm for lm in sorted(obs) if obs[lm] <= {pose}]
        core.marginalize([pose] + gone)
