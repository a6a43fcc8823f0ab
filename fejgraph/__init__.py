"""fejgraph: consistent sliding-window estimation on GTSAM with First-Estimates Jacobians."""
from fejgraph.first_estimates import FirstEstimates
from fejgraph.fixed_lag import FixedLagSmoother, FixedLagSmootherResult
from fejgraph.observability import ObservabilityMonitor
from fejgraph.policies import Policy
from fejgraph.variants import Variant

__all__ = ["FirstEstimates", "FixedLagSmoother", "FixedLagSmootherResult", "ObservabilityMonitor", "Policy",
           "Variant"]
