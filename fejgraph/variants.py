"""Estimator variants (DESIGN.md, "Estimator variants")."""
from __future__ import annotations

from enum import Enum


class Variant(Enum):
    """Which estimator runs.

    BATCH: all states, re-linearized every step (the paper's BA).
    FEJ: sliding window, Jacobians at first estimates (M-VO / FEJ).
    STANDARD: sliding window, Jacobians at current estimates, prior at its old point (S-VO / No-FEJ).
    FIXED: sliding window, states in x_R held at their values at marginalization (FE-VO).
    LOCK_BATCH / LOCK_INCREMENTAL: GTSAM's BatchFixedLagSmoother / IncrementalFixedLagSmoother as they are.
    """

    BATCH = "batch"
    FEJ = "fej"
    STANDARD = "standard"
    FIXED = "fixed"
    LOCK_BATCH = "lock-batch"
    LOCK_INCREMENTAL = "lock-incremental"

    @classmethod
    def parse(cls, name: str) -> "Variant":
        try:
            return cls(name.strip().lower())
        except ValueError:
            raise ValueError(f"unknown variant {name!r}; choose from {', '.join(v.value for v in cls)}") from None

    @property
    def uses_fej(self) -> bool:
        return self is Variant.FEJ

    @property
    def is_gtsam(self) -> bool:
        return self in (Variant.LOCK_BATCH, Variant.LOCK_INCREMENTAL)
