"""custom_factors.values: one reader for every type a gtsam.Values holds, and mixed points that keep the type."""
import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from custom_factors.values import MixedPoint, getter_for, value_at, value_type


@pytest.mark.parametrize("value, kw, name", [
    (gtsam.Pose3(gtsam.Rot3.Rz(0.3), np.array([1.0, 2.0, 3.0])), None, "Pose3"),
    (gtsam.Unit3(np.array([0.0, 0.6, 0.8])), None, "Unit3"),
    (gtsam.NavState(gtsam.Pose3(), np.array([1.0, 0.0, 0.0])), None, "NavState"),
    (gtsam.Cal3DS2(500.0, 500.0, 0.0, 320.0, 240.0, 0.1, 0.01, 0.0, 0.0), None, "Cal3DS2"),
    (np.array([1.0, 2.0, 3.0]), "point3", "Point3"),        # a fixed-size Vector3
    (np.array([1.0, 2.0, 3.0]), None, "Vector"),            # a dynamic vector
    (np.arange(7.0), None, "Vector"),
])
def test_value_type_and_value_at(value, kw, name):
    v = gtsam.Values()
    v.insert(X(0), **{kw: value}) if kw else v.insert(X(0), value)
    assert value_type(v, X(0)) == name
    assert getter_for(v, X(0)) == "at" + name
    got = value_at(v, X(0))
    if isinstance(value, np.ndarray):
        np.testing.assert_array_equal(got, value)
    else:
        assert got.equals(value, 1e-12)


def test_mixed_point_keeps_a_fixed_size_point_fixed_size():
    """A first estimate of a Point3 (Vector3) is inserted as a Point3 again, not as a dynamic Vector."""
    cur = gtsam.Values()
    cur.insert(L(0), point3=np.array([1.0, 2.0, 3.0]))
    cur.insert(X(0), gtsam.Pose2(1.0, 0.0, 0.1))
    mixed = MixedPoint([L(0), X(0)], {L(0): np.array([0.5, 0.5, 0.5])}).build(cur)
    assert value_type(mixed, L(0)) == "Point3"
    np.testing.assert_array_equal(mixed.atPoint3(L(0)), [0.5, 0.5, 0.5])
    assert mixed.atPose2(X(0)).equals(gtsam.Pose2(1.0, 0.0, 0.1), 0.0)
