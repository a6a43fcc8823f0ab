"""GTSAM value types embedded in the core state's kinds (fejgraph.kinds): the round trips, the charts
(the core's ``T Exp(d)`` on the used columns is GTSAM's own retraction), and the pins (zero residual at
every embedded value, Jacobians that decouple the pinned directions from the used ones)."""
import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from custom_factors.lie import se3_exp
from fejgraph.kinds import (SPEC_BIAS, SPEC_DOUBLE, SPEC_POINT3, SPEC_POSE2, SPEC_POSE3, SPEC_ROT2, SPEC_ROT3,
                            read_value, vector_spec)
from fejgraph.state import BIAS, KIND_DIM, POINT, POSE

RNG = np.random.default_rng(21)
VALUES = {
    "Pose3": gtsam.Pose3(gtsam.Rot3.RzRyRx(0.3, -0.2, 1.1), np.array([1.0, -2.0, 0.5])),
    "Pose2": gtsam.Pose2(1.5, -0.7, 2.3),
    "Rot3": gtsam.Rot3.RzRyRx(-0.4, 0.9, 0.2),
    "Rot2": gtsam.Rot2.fromAngle(-1.2),
    "Point3": np.array([0.3, 4.0, -1.0]),
    "Double": 2.5,
    "Bias": gtsam.imuBias.ConstantBias(np.array([0.1, 0.2, 0.3]), np.array([-0.01, 0.02, 0.03])),
}
EXPECTED = {"Pose3": SPEC_POSE3, "Pose2": SPEC_POSE2, "Rot3": SPEC_ROT3, "Rot2": SPEC_ROT2, "Point3": SPEC_POINT3,
            "Double": SPEC_DOUBLE, "Bias": SPEC_BIAS}
DIMS = {"Pose3": 6, "Pose2": 3, "Rot3": 3, "Rot2": 1, "Point3": 3, "Double": 1, "Bias": 6}


def _values(name):
    v = gtsam.Values()
    val = VALUES[name]
    if name == "Double":
        v.insert(X(0), float(val))
    else:
        v.insert(X(0), val)
    return v


def _same(a, b):
    if hasattr(a, "equals"):
        return a.equals(b, 1e-12)
    return np.allclose(np.asarray(a, float), np.asarray(b, float), atol=1e-12, rtol=0)


@pytest.mark.parametrize("name", list(VALUES))
def test_read_value_finds_the_spec_and_the_core_value_round_trips(name):
    spec, v = read_value(_values(name), X(0), DIMS[name])
    assert spec is EXPECTED[name] and spec.dim == DIMS[name]
    core = spec.to_core(v)
    assert np.shape(core) == {POSE: (4, 4), POINT: (3,), BIAS: (6,)}[spec.kind]
    assert _same(spec.from_core(core), VALUES[name])
    assert len(spec.col_index()) == spec.dim and set(spec.col_index()) <= set(range(KIND_DIM[spec.kind]))


@pytest.mark.parametrize("d", range(1, 7))
def test_vectors_ride_on_point3_or_bias(d):
    spec = vector_spec(d)
    assert spec is vector_spec(d)                                     # one spec per dimension
    assert spec.kind == (POINT if d <= 3 else BIAS) and spec.dim == d
    x = RNG.normal(size=d)
    v = gtsam.Values()
    v.insert(X(0), x)
    got, val = read_value(v, X(0), d)
    assert got is spec and np.array_equal(spec.from_core(spec.to_core(val)), x)
    core = spec.to_core(x)
    assert np.all(core[d:] == 0) and np.array_equal(core[:d], x)
    if d != 3:
        e, (J,) = spec.pin.evaluate({"z": np.zeros((1, spec.pin.residual_dim))}, (core[None],))
        assert np.all(e == 0) and np.array_equal(J[0], np.eye(KIND_DIM[spec.kind])[d:])
    assert vector_spec(7) is None


@pytest.mark.parametrize("name", ["Pose2", "Rot3", "Rot2"])
def test_core_retraction_on_the_used_columns_is_gtsams(name):
    spec = EXPECTED[name]
    val = VALUES[name]
    for _ in range(5):
        du = RNG.normal(0, 0.3, spec.dim)
        d = np.zeros(6)
        d[spec.col_index()] = du
        moved = spec.from_core(spec.to_core(val) @ se3_exp(d))
        ref = val.retract(du) if name != "Rot3" else val.compose(gtsam.Rot3.Expmap(du))
        assert _same(moved, ref), (name, du)


@pytest.mark.parametrize("name", ["Pose2", "Rot3", "Rot2"])
def test_pose_pins_vanish_on_embedded_values_and_decouple_the_used_directions(name):
    spec = EXPECTED[name]
    pin = spec.pin
    T = spec.to_core(VALUES[name])
    z = np.zeros((1, pin.residual_dim))
    e, (J,) = pin.evaluate({"z": z}, (T[None],))
    assert np.abs(e).max() < 1e-15
    used = spec.col_index()
    assert np.abs(J[0][:, used]).max() == 0.0                         # no information on the used columns
    assert np.linalg.matrix_rank(J[0]) == pin.residual_dim == 6 - spec.dim   # all the others are pinned
    h = 1e-6                                                          # the Jacobian is d e(T Exp(d)) / dd
    num = np.stack([(pin.evaluate({"z": z}, ((T @ se3_exp(h * np.eye(6)[i]))[None],), jacobians=False)[0]
                     - pin.evaluate({"z": z}, ((T @ se3_exp(-h * np.eye(6)[i]))[None],), jacobians=False)[0])[0]
                    / (2 * h) for i in range(6)], axis=1)
    np.testing.assert_allclose(J[0], num, atol=1e-8)


def test_unsupported_types_name_the_key():
    v = gtsam.Values()
    v.insert(X(3), gtsam.Cal3_S2(500.0, 500.0, 0.0, 320.0, 240.0))
    with pytest.raises(TypeError, match=r"x3: .*not supported by fejgraph.FixedLagSmoother"):
        read_value(v, X(3), 5)
