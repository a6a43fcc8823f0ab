"""The interface between the drop-in and the estimator it drives: one fixed-lag window.

The drop-in (:mod:`fejgraph.fixed_lag.drop_in`) converts and checks the input and keeps the keys'
bookkeeping; a window optimizes, marginalizes and answers the queries. Two implement it:
:class:`~fejgraph.fixed_lag.core_window.CoreWindow` (fejgraph's core) and
:class:`~fejgraph.fixed_lag.lock_window.LockWindow` (GTSAM's own smoothers).
"""
from __future__ import annotations

from abc import ABC, abstractmethod

import gtsam
import numpy as np

from fejgraph.engine.smoother import Smoother
from fejgraph.fixed_lag.result import FixedLagSmootherResult
from fejgraph.variants import Variant

__all__ = ["Window"]


class Window(ABC):
    """One fixed-lag window of ``variant`` with lag ``lag``; ``smoother`` is the estimator underneath."""

    core: Smoother | None = None     #: the FEJ core (None for GTSAM's own smoothers)
    monitor = None                   #: the core's ObservabilityMonitor, or None
    passthrough = None               #: whose other public attributes the drop-in exposes (GTSAM's smoother)

    def __init__(self, variant: Variant, lag: float):
        self.variant, self.lag = variant, lag
        self.smoother = None

    def set_lag(self, lag: float) -> None:
        self.lag = lag

    @abstractmethod
    def timestamps(self) -> dict:
        """``{key: stamp}`` of the active keys that have one."""

    @abstractmethod
    def n_slots(self) -> int:
        """Factor slots, holes included (what ``factorsToRemove`` indexes)."""

    @abstractmethod
    def check_factors(self, factors, theta: gtsam.Values) -> None:
        """Raise if a new factor cannot enter the window (before anything changes)."""

    @abstractmethod
    def update(self, factors, theta: gtsam.Values, stamps: dict, remove: list, new_keys: list,
               keys) -> FixedLagSmootherResult:
        """Insert, add, remove, optimize, marginalize (all or nothing); ``keys``: the active keys before."""

    @abstractmethod
    def estimate(self) -> gtsam.Values:
        """The active values (not a copy)."""

    def first_estimate(self, key: int):
        """``key``'s first estimate in its type, or None."""
        return None

    @abstractmethod
    def marginal_covariance(self, key: int, recoveries: dict) -> np.ndarray:
        """``key``'s marginal covariance; ``recoveries`` counts how each was recovered (core only)."""

    @abstractmethod
    def linearization_point(self) -> gtsam.Values: ...

    @abstractmethod
    def delta(self) -> gtsam.VectorValues: ...

    def ordering(self, keys) -> gtsam.Ordering:
        """``keys`` (the active keys in insertion order) as an ordering."""
        o = gtsam.Ordering()
        for k in keys:
            o.push_back(k)
        return o

    @abstractmethod
    def factors(self) -> gtsam.NonlinearFactorGraph:
        """The active factors in GTSAM's slot layout (holes are None)."""
