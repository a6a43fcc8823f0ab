"""The GTSAM type of each value, read from ``gtsam.Values`` itself.

``gtsam.Values`` holds any type GTSAM knows (Pose2/3, Rot2/3, Point2/3, Unit3, NavState,
``imuBias.ConstantBias``, vectors of any size, calibrations, cameras, ...), and every chart
(``retract``/``localCoordinates``) the engine uses is GTSAM's own. Python has no typed
``Values.at``; the stored type is read once per key from GTSAM's own type-mismatch message
(one failed ``atDouble``: about 7 us), then the typed accessor ``Values.at<Type>`` is used.

Which types get a *first estimate* (DESIGN: states in the unobservable subspace, poses,
velocities and landmarks; biases and calibrations never, Chen et al. Alg. 1) is
:func:`default_has_first_estimate`.
"""
from __future__ import annotations

import re

import gtsam

__all__ = ["value_type", "typed_value", "default_has_first_estimate", "NO_FIRST_ESTIMATE_TYPES", "VECTOR_SPACE_TYPES"]

_STORED = re.compile(r"type stored in Values is gtsam::GenericValue<(.+?)\s*> but requested")
_EIGEN = re.compile(r"Eigen::Matrix<double, (-?\d+), (-?\d+)")
_TEMPLATE = re.compile(r"^(\w+)<(\w+)>$")
#: GTSAM's templated C++ names whose ``Values`` accessor is named otherwise
_TEMPLATE_NAMES = {"SO<3>": "SO3", "SO<4>": "SO4", "SO<-1>": "SOn", "ExtendedPose3<-1, void>": "ExtendedPose3d",
                   "ExtendedPose3<2, void>": "Se23"}

#: Types that never get a first estimate: IMU biases and camera calibrations.
NO_FIRST_ESTIMATE_TYPES = frozenset({"ConstantBias", "Cal3_S2", "Cal3DS2", "Cal3Bundler", "Cal3_S2Stereo",
                                     "Cal3Fisheye", "Cal3Unified", "Cal3f"})

#: Types whose chart is the vector difference (``a.localCoordinates(b) = b - a``): a linear factor on
#: them anchored at one point equals, exactly, one anchored at any other.
VECTOR_SPACE_TYPES = frozenset({"Double", "Point2", "Point3", "Vector", "ConstantBias"})


def _name_of(cpp: str) -> str:
    m = _EIGEN.match(cpp)
    if m:
        rows, cols = int(m.group(1)), int(m.group(2))
        if cols == 1:
            return {2: "Point2", 3: "Point3"}.get(rows, "Vector")
        return "Matrix"
    name = cpp.replace("gtsam::", "").replace("imuBias::", "")
    name = _TEMPLATE_NAMES.get(name, name)
    m = _TEMPLATE.match(name)
    if m:      # PinholeCamera<Cal3_S2> -> PinholeCameraCal3_S2, PinholePose<Cal3DS2> -> PinholePoseCal3DS2
        name = m.group(1) + m.group(2)
    return name


#: likely types per tangent dimension, tried first by their accessor (a success costs ~1 us, a
#: type-mismatch exception far more)
_LIKELY = {1: ("Double",), 2: ("Point2", "Unit3"), 3: ("Pose2", "Point3", "Rot3"), 6: ("Pose3", "ConstantBias"),
           9: ("NavState",)}


def value_type(values: gtsam.Values, key: int, dim: int | None = None) -> str:
    """The accessor name of the type stored at ``key`` (``"Pose3"``, ``"Vector"``, ``"NavState"``, ...)."""
    for name in _LIKELY.get(dim, ()):
        try:
            getattr(values, f"at{name}")(key)
        except RuntimeError:
            continue
        if name in ("Point2", "Point3"):      # a dynamic Vector also reads as a fixed-size point
            break
        return name
    try:
        values.atDouble(key)
        return "Double"
    except RuntimeError as e:
        m = _STORED.search(str(e))
        if m is None:
            raise
        return _name_of(m.group(1))


def typed_value(values: gtsam.Values, key: int, type_name: str):
    """``values.at<type_name>(key)`` (dynamic vectors as ``atVector``)."""
    return getattr(values, f"at{type_name}")(key)


def default_has_first_estimate(key: int, type_name: str) -> bool:
    """DESIGN rule: every state gets a first estimate except biases and calibrations."""
    return type_name not in NO_FIRST_ESTIMATE_TYPES
