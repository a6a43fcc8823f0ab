"""FEJ-aware GTSAM factors: batched numpy kernels, CustomFactor builders and a wrapper for native factors."""
