"""The studies' estimator core (its Levenberg-Marquardt settings: :mod:`fejgraph.backends.lm`).

Every study back end drives :class:`fejgraph.engine.Smoother`, the core of
``fejgraph.FixedLagSmoother``. A sweep records the core's name (:data:`CORE`) with its parameters;
one saved by an earlier version on the batched-kernel core (``"kernels"``, or no name: the sweeps made
before the name was recorded) cannot be resumed by this one, and :func:`check_saved_core` says which
version can.
"""
from __future__ import annotations

__all__ = ["CORE", "REMOVED_CORES", "check_saved_core"]

#: the name a sweep records for its estimator core
CORE = "engine"
#: cores of earlier versions: name -> the last commit that has it
REMOVED_CORES = {"kernels": "4be556b"}


def check_saved_core(core: str | None) -> str:
    """:data:`CORE` if a saved sweep's ``core`` (None: not recorded, the kernels core's sweeps) is it,
    else ``ValueError`` naming the version that ran it."""
    core = "kernels" if core is None else str(core)
    if core == CORE:
        return core
    if core in REMOVED_CORES:
        rev = REMOVED_CORES[core]
        raise ValueError(f"this sweep ran on the {core!r} core (fejgraph.SlidingWindowSmoother on batched numpy "
                         f"kernels), which this version no longer has; resume it with the version that has it "
                         f"(git checkout {rev}), or start a new sweep")
    raise ValueError(f"unknown estimator core {core!r} in the saved sweep (this version has {CORE!r})")
