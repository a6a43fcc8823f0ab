"""What every port shares: the step record, the port record, the examples' own modules, the lag rule.

A *port* is one of GTSAM's Python examples (shipped in the wheel, ``gtsam/examples``) fed to a
fixed-lag smoother: the same factors, values and noise models the example builds, cut into
``Step`` s of ``(new factors, new values, new timestamps)``. Where the example feeds its
estimator's estimate back into the next initial values (or into its loop-closure test), the
port records the steps once with :class:`LiveEstimate` (GTSAM's ``BatchFixedLagSmoother``,
multifrontal QR, the same lag); every smoother then replays the same recorded steps.
"""
from __future__ import annotations

import contextlib
import importlib
import io
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import gtsam

__all__ = ["Step", "Port", "example_module", "lag_time", "first_marginalization", "LiveEstimate",
           "values_difference", "EXAMPLES_DIR"]

EXAMPLES_DIR = Path(gtsam.__file__).parent / "examples"


@dataclass
class Step:
    """One ``update``: the new factors, the new values and the timestamps (key -> seconds)."""

    factors: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    stamps: dict


@dataclass
class Port:
    """A ported example: its steps, the smoother lag [s] they were recorded for, and its own iSAM2 params."""

    name: str                    #: the example's file stem, e.g. ``Pose2ISAM2Example``
    steps: list                  #: list of :class:`Step`
    lag: float                   #: smoother lag [s] (window of ``lag_steps`` states, see :func:`lag_time`)
    lag_steps: int               #: states kept in the window
    isam2_params: Callable[[], gtsam.ISAM2Params] = field(repr=False)   #: fresh copy of the example's own
    example_steps: int = 0       #: the example's own length in steps (the port extends past it)
    notes: str = ""              #: what the port had to decide that the example leaves open


def example_module(stem: str):
    """Import ``gtsam/examples/<stem>.py`` from the installed wheel, silencing what it prints on import.

    The examples directory is put on ``sys.path`` too: ``CombinedImuFactorExample`` imports
    ``PreintegrationExample`` as a top-level module.
    """
    if str(EXAMPLES_DIR) not in sys.path:
        sys.path.append(str(EXAMPLES_DIR))
    with contextlib.redirect_stdout(io.StringIO()):
        return importlib.import_module(f"gtsam.examples.{stem}")


def lag_time(lag_steps: int, period: float) -> float:
    """Smoother lag that keeps ``lag_steps`` states stamped ``period`` apart: ``(lag_steps - 0.5) period``.

    GTSAM marginalizes a key when ``stamp < latest - lag``; the half period keeps float
    rounding of the stamps away from that boundary.
    """
    if lag_steps < 1:
        raise ValueError(f"lag_steps must be >= 1, got {lag_steps}")
    return (lag_steps - 0.5) * period


def first_marginalization(steps: list, lag: float) -> int | None:
    """Index of the first step whose ``update`` marginalizes a key under GTSAM's rule, or None."""
    stamps: dict = {}
    for i, step in enumerate(steps):
        stamps.update(step.stamps)
        cut = max(stamps.values()) - lag
        if any(t < cut for t in stamps.values()):
            return i
    return None


class LiveEstimate:
    """The estimator a port's recorder feeds, for the estimate an example reads back.

    ``gtsam.BatchFixedLagSmoother`` with GTSAM's default LM parameters and multifrontal QR
    (the Cholesky default stops on ``IMUKittiExampleGPS``'s first update in GTSAM 4.3).
    """

    def __init__(self, lag: float):
        lm = gtsam.LevenbergMarquardtParams()
        lm.setLinearSolverType("MULTIFRONTAL_QR")
        self.smoother = gtsam.BatchFixedLagSmoother(lag, lm)

    def update(self, step: Step) -> gtsam.Values:
        self.smoother.update(step.factors, step.values, step.stamps)
        return self.smoother.calculateEstimate()


def values_difference(ref: gtsam.Values, est: gtsam.Values) -> float:
    """``max |ref.localCoordinates(est)|`` over the keys both hold (inf-norm over all tangent components)."""
    common = set(ref.keys()) & set(est.keys())
    if not common:
        return float("nan")
    a, b = gtsam.Values(ref), gtsam.Values(est)
    for v in (a, b):
        for k in list(v.keys()):
            if k not in common:
                v.erase(k)
    d = a.localCoordinates(b)
    return max(float(abs(d.at(k)).max()) if d.at(k).size else 0.0 for k in common)
