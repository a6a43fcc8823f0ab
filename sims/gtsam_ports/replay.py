"""Run a port's steps through a fixed-lag smoother: update times, estimates, and how it ended.

Any object with GTSAM's fixed-lag ``update(factors, values, timestamps)`` and
``calculateEstimate()`` works (``gtsam.BatchFixedLagSmoother``,
``gtsam.IncrementalFixedLagSmoother``, ``fejgraph.FixedLagSmoother``). An exception ends the
run and is recorded, never raised: a ``TypeError`` as a refusal of the input, anything else
as a failure at that step.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sims.gtsam_ports.common import first_marginalization, values_difference

__all__ = ["Replay", "replay", "compare"]


@dataclass
class Replay:
    """One smoother over one port's steps."""

    times_ms: np.ndarray                       #: process CPU time of each completed ``update`` [ms]
    iterations: np.ndarray                     #: ``getIterations()`` of each completed update's result
    estimates: list = field(repr=False)        #: ``calculateEstimate()`` after each completed update
    status: str = "ok"                         #: ``ok``, ``refused at step k: ...`` or ``failed at step k: ...``

    @property
    def completed(self) -> bool:
        return self.status == "ok"


def _one_line(exc: BaseException) -> str:
    """``Type: first sentence`` of the message (GTSAM's go on for a paragraph)."""
    text = " ".join(str(exc).split())
    cut = text.find(". ")
    text = text[:cut + 1] if cut > 0 else text
    return f"{type(exc).__name__}: {text[:200]}" if text else type(exc).__name__


def replay(make_smoother, steps: list, keep_estimates: bool = True) -> Replay:
    """Feed ``steps`` to ``make_smoother()``; construction errors are recorded like update errors."""
    times, iters, estimates = [], [], []
    try:
        smoother = make_smoother()
    except Exception as exc:                    # noqa: BLE001 - recorded, reported per smoother
        kind = "refused" if isinstance(exc, TypeError) else "failed"
        return Replay(np.zeros(0), np.zeros(0), [], f"{kind} at construction: {_one_line(exc)}")
    for k, step in enumerate(steps):
        try:
            t0 = time.process_time()    # CPU, not wall: a loaded machine leaves it (nearly) unchanged
            result = smoother.update(step.factors, step.values, step.stamps)
            times.append((time.process_time() - t0) * 1e3)
            iters.append(result.getIterations())
            if keep_estimates:
                estimates.append(smoother.calculateEstimate())
        except Exception as exc:                # noqa: BLE001 - recorded, reported per smoother
            kind = "refused" if isinstance(exc, TypeError) else "failed"
            return Replay(np.asarray(times), np.asarray(iters), estimates, f"{kind} at step {k}: {_one_line(exc)}")
    return Replay(np.asarray(times), np.asarray(iters), estimates)


def compare(ref: Replay, other: Replay, steps: list, lag: float) -> tuple[float, float]:
    """Max estimate difference of ``other`` against ``ref`` (:func:`values_difference`, inf-norm of the
    local coordinates over the keys both hold): (up to and including the first update that
    marginalizes, after it). NaN where either has no such step."""
    k_m = first_marginalization(steps, lag)
    n = min(len(ref.estimates), len(other.estimates))
    last_pre = n - 1 if k_m is None else min(k_m, n - 1)
    pre = [values_difference(ref.estimates[k], other.estimates[k]) for k in range(last_pre + 1)]
    post = [values_difference(ref.estimates[k], other.estimates[k]) for k in range(last_pre + 1, n)]
    return (max(pre) if pre else float("nan"), max(post) if post else float("nan"))
