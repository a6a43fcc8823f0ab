"""Fuzz (hypothesis) of FixedLagSmoother.update: random finite and non-finite measurements, sigmas,
keys and timestamps. Nothing but fejgraph's typed errors escapes, and after every rejected call the
smoother's state equals its state before, key for key."""
from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fejgraph import FixedLagSmoother
from fejgraph.errors import FejgraphError

FLOATS = st.one_of(st.floats(-5, 5, allow_nan=False), st.sampled_from([math.nan, math.inf, -math.inf, 0.0]))
SIGMAS = st.one_of(st.floats(1e-3, 10.0), st.sampled_from([math.nan, math.inf, 0.0, -1.0]))


def _state(sm: FixedLagSmoother) -> tuple:
    est = sm.calculateEstimate()
    return (dict(sm.timestamps()), {int(k): est.atPose2(k).matrix().tobytes() for k in est.keys()},
            sm.core.num_factors(), sm.core.first.size())


@st.composite
def updates(draw):
    n = draw(st.integers(1, 6))
    out = []
    for _ in range(n):
        kind = draw(st.sampled_from(["between", "prior", "stamp-only", "new-only"]))
        a = draw(st.integers(0, 8))
        b = draw(st.integers(0, 8))
        meas = (draw(FLOATS), draw(FLOATS), draw(FLOATS))
        sig = (draw(SIGMAS), draw(SIGMAS), draw(SIGMAS))
        value = (draw(FLOATS), draw(FLOATS), draw(FLOATS))
        stamp = draw(st.one_of(st.floats(0, 20, allow_nan=False), st.sampled_from([math.nan, math.inf])))
        out.append((kind, a, b, meas, sig, value, stamp))
    return out


def _step(sm, kind, a, b, meas, sig, value, stamp):
    g, v, ts = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
    try:
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(sig))
    except (RuntimeError, ValueError):      # GTSAM refuses to build it (negative sigma): the user's problem
        noise = gtsam.noiseModel.Isotropic.Sigma(3, 1.0)
    if kind in ("between", "new-only"):
        v.insert(X(b), gtsam.Pose2(*value))
        ts[X(b)] = stamp
    if kind == "between":
        g.add(gtsam.BetweenFactorPose2(X(a), X(b), gtsam.Pose2(*meas), noise))
    elif kind == "prior":
        g.add(gtsam.PriorFactorPose2(X(a), gtsam.Pose2(*meas), noise))
    elif kind == "stamp-only":
        ts[X(a)] = stamp
    sm.update(g, v, ts)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(updates())
def test_update_raises_only_typed_errors_and_rejections_change_nothing(steps):
    sm = FixedLagSmoother(2.0)
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    v.insert(X(0), gtsam.Pose2())
    g.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 0.1)))
    sm.update(g, v, {X(0): 0.0})
    for step in steps:
        before = _state(sm)
        try:
            _step(sm, *step)
        except FejgraphError as exc:
            assert str(exc)
            assert _state(sm) == before, f"rejected {step} changed the smoother: {exc}"
        else:
            est = sm.calculateEstimate()
            for k in est.keys():
                assert np.all(np.isfinite(est.atPose2(k).matrix())), f"accepted {step} left a non-finite estimate"
