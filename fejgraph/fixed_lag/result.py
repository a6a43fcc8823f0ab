"""What ``FixedLagSmoother.update`` returns: GTSAM's ``FixedLagSmootherResult``."""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FixedLagSmootherResult"]


@dataclass
class FixedLagSmootherResult:
    """What ``update`` returns: GTSAM's ``FixedLagSmootherResult`` getters, plus attributes."""

    iterations: int = 0
    intermediateSteps: int = 0
    nonlinearVariables: int = 0
    linearVariables: int = 0
    error: float = 0.0
    marginalizedKeys: tuple = ()
    marginalFactorIndices: tuple = ()
    deletedFactorIndices: tuple = ()
    wall_ms: float = 0.0

    def getIterations(self) -> int:
        return self.iterations

    def getIntermediateSteps(self) -> int:
        return self.intermediateSteps

    def getNonlinearVariables(self) -> int:
        return self.nonlinearVariables

    def getLinearVariables(self) -> int:
        return self.linearVariables

    def getError(self) -> float:
        return self.error

    def getMarginalFactorIndices(self) -> list:
        return list(self.marginalFactorIndices)

    def getDeletedFactorIndices(self) -> list:
        return list(self.deletedFactorIndices)

    def print(self, s: str = "") -> None:  # noqa: A003 - GTSAM's name
        print(f"{s}FixedLagSmootherResult(iterations={self.iterations}, error={self.error:.6g}, "
              f"marginalized={len(self.marginalizedKeys)})")
