"""The LOCK variants: GTSAM's own ``BatchFixedLagSmoother`` / ``IncrementalFixedLagSmoother`` behind fejgraph's API.

Captured at import: tests replace ``gtsam.BatchFixedLagSmoother`` by fejgraph's class, and the
LOCK variants must still reach GTSAM's.
"""
from __future__ import annotations

import gtsam

GTSAM_BATCH = gtsam.BatchFixedLagSmoother
GTSAM_INCREMENTAL = gtsam.IncrementalFixedLagSmoother

__all__ = ["GTSAM_BATCH", "GTSAM_INCREMENTAL"]
