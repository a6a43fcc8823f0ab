"""The first-estimate store (fejgraph.first_estimates): recorded once, never changed, copied on record,
forgotten on discard, and the mixed linearization point it gives."""
import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, L, V, X

from custom_factors.values import value_at
from fejgraph.errors import DuplicateKeyError
from fejgraph.first_estimates import FirstEstimates


def test_record_keeps_the_first_value_and_set_refuses_to_overwrite():
    fe = FirstEstimates()
    p0, p1 = gtsam.Pose3(gtsam.Rot3.Rz(0.1), np.array([1.0, 0, 0])), gtsam.Pose3()
    assert fe.record(X(0), p0) and not fe.record(X(0), p1)
    assert fe.get(X(0)).equals(p0, 0.0) and X(0) in fe and fe.has(X(0))
    with pytest.raises(DuplicateKeyError, match="x0 already has a first estimate"):
        fe.set(X(0), p1)
    fe.set(L(1), np.array([1.0, 2.0, 3.0]))
    assert fe.get(V(9)) is None and V(9) not in fe
    assert len(fe) == 2 and set(fe) == set(fe.keys()) == {X(0), L(1)}


def test_recorded_values_are_copies():
    fe = FirstEstimates()
    p = np.array([1.0, 2.0, 3.0])
    fe.record(L(0), p)
    p[0] = 99.0                                          # the caller's array changes later
    np.testing.assert_array_equal(fe.get(L(0)), [1.0, 2.0, 3.0])
    rot = gtsam.Rot3.Rx(0.2)
    nav = gtsam.NavState(rot, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    for i, v in enumerate([gtsam.Pose3(rot, np.ones(3)), gtsam.Pose2(1.0, 2.0, 0.3), rot, nav]):
        assert fe.record(X(10 + i), v)
        assert fe.get(X(10 + i)) is not v and fe.get(X(10 + i)).equals(v, 0.0)


def test_discard_forgets_and_a_key_may_then_be_recorded_again():
    fe = FirstEstimates()
    fe.record(X(0), gtsam.Pose3())
    fe.record(X(1), gtsam.Pose3())
    fe.discard([X(0), X(7)])                             # unknown keys are ignored
    assert fe.keys() == [X(1)]
    assert fe.record(X(0), gtsam.Pose3(gtsam.Rot3.Ry(0.3), np.zeros(3)))


def test_mixed_values_take_first_estimates_where_they_exist():
    cur = gtsam.Values()
    cur.insert(X(0), gtsam.Pose3(gtsam.Rot3.Rz(0.5), np.array([0.0, 1.0, 0.0])))
    cur.insert(L(0), np.array([4.0, 5.0, 6.0]))
    cur.insert(B(0), gtsam.imuBias.ConstantBias(np.ones(3), np.zeros(3)))
    cur.insert(V(0), np.array([1.0, 0.0, 0.0]))
    fe = FirstEstimates()
    first_pose = gtsam.Pose3(gtsam.Rot3.Rz(0.4), np.array([0.0, 0.9, 0.0]))
    fe.record(X(0), first_pose)
    fe.record(L(0), np.array([4.1, 5.0, 6.0]))
    mixed = fe.mixed_values(cur, [X(0), L(0), B(0), V(0)])
    assert mixed.atPose3(X(0)).equals(first_pose, 0.0)
    np.testing.assert_array_equal(mixed.atVector(L(0)), [4.1, 5.0, 6.0])
    assert mixed.atConstantBias(B(0)).equals(cur.atConstantBias(B(0)), 0.0)   # no first estimate: current
    np.testing.assert_array_equal(mixed.atVector(V(0)), cur.atVector(V(0)))
    assert mixed.size() == 4
    with pytest.raises(KeyError, match="x7"):          # a key the current values lack, first estimate or not
        fe.mixed_values(cur, [X(0), X(7)])


def test_value_at_reads_any_type_and_names_a_missing_key():
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose2(1.0, 2.0, 0.3))
    v.insert(X(1), 2.5)
    assert value_at(v, X(0)).equals(gtsam.Pose2(1.0, 2.0, 0.3), 0.0) and value_at(v, X(1)) == 2.5
    with pytest.raises(KeyError, match="x5"):
        value_at(v, X(5))
    v.insert(X(2), gtsam.Cal3_S2(500.0, 500.0, 0.0, 320.0, 240.0))
    assert value_at(v, X(2)).equals(gtsam.Cal3_S2(500.0, 500.0, 0.0, 320.0, 240.0), 1e-12)
