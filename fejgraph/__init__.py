"""fejgraph: consistent sliding-window estimation on GTSAM with First-Estimates Jacobians."""
from fejgraph.first_estimates import FirstEstimates

__all__ = ["FirstEstimates"]
