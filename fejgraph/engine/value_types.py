"""What the engine does per value type (the type itself is read by :func:`custom_factors.values.value_type`;
every chart, ``retract``/``localCoordinates``, the engine uses is GTSAM's own).

Which types get a *first estimate* (DESIGN: states in the unobservable subspace, poses,
velocities and landmarks; biases and calibrations never, Chen et al. Alg. 1) is
:func:`default_has_first_estimate`.
"""
from __future__ import annotations

__all__ = ["default_has_first_estimate", "NO_FIRST_ESTIMATE_TYPES", "VECTOR_SPACE_TYPES"]

#: Types that never get a first estimate: IMU biases and camera calibrations.
NO_FIRST_ESTIMATE_TYPES = frozenset({"ConstantBias", "Cal3_S2", "Cal3DS2", "Cal3Bundler", "Cal3_S2Stereo",
                                     "Cal3Fisheye", "Cal3Unified", "Cal3f"})

#: Types whose chart is the vector difference (``a.localCoordinates(b) = b - a``): a linear factor on
#: them anchored at one point equals, exactly, one anchored at any other.
VECTOR_SPACE_TYPES = frozenset({"Double", "Point2", "Point3", "Vector", "ConstantBias"})


def default_has_first_estimate(key: int, type_name: str) -> bool:
    """DESIGN rule: every state gets a first estimate except biases and calibrations."""
    return type_name not in NO_FIRST_ESTIMATE_TYPES
