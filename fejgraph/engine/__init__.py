"""The estimator core: one smoother class on GTSAM's C++ for every variant, study and the drop-in."""
from fejgraph.engine.lm import LMSettings
from fejgraph.engine.smoother import Marginalization, Smoother

__all__ = ["LMSettings", "Marginalization", "Smoother"]
