"""GTSAM's own Python examples ported to fixed-lag smoothing (``sims.gtsam_ports``): fejgraph's FEJ
smoother gives ``gtsam.BatchFixedLagSmoother``'s estimates, to 1e-6, up to and including the
first update that marginalizes (before it no smoother linearizes a marginal, so both solve
the same batch problem). Both get the same ``LevenbergMarquardtParams`` with tolerances
1e-10, so that optima are compared, not stopping points (at GTSAM's 1e-5, an LM damping with
``lambda diag(H)`` instead of BFLS's ``lambda I`` stopped 0.2 away on the combined-IMU port).
A port fejgraph cannot yet match is an ``xfail(strict=True)`` naming why, so it turns into a
visible failure once the core handles it.
"""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fejgraph.fixed_lag import FixedLagSmoother
from sims.gtsam_ports import PORTS, build_port, first_marginalization
from sims.gtsam_ports.common import example_module
from sims.gtsam_ports.pose_graphs import loop_closure_pose2, loop_closure_pose3
from sims.gtsam_ports.replay import compare, replay

LAG_STEPS = 10        # the bench's default
TOL = 1e-6
# Where GTSAM's Cholesky stops (IMUKittiExampleGPS at x21, CombinedImuFactorExample at x9), BFLS
# runs on MULTIFRONTAL_QR, and fejgraph is given the same linearSolverType (its QR path).
XFAIL: dict = {}
# BFLS rejects this example's step 0 (X(1) has a value but no factor: "inconsistent arguments"),
# so it is compared through its X1-deferred twin in test_imu_x1_without_factor.
NO_BFLS = {"ImuFactorISAM2Example"}


def lm_params(qr: bool = False) -> gtsam.LevenbergMarquardtParams:
    lm = gtsam.LevenbergMarquardtParams()
    lm.setRelativeErrorTol(1e-10)
    lm.setAbsoluteErrorTol(1e-10)
    if qr:
        lm.setLinearSolverType("MULTIFRONTAL_QR")
    return lm


def bfls_reference(port):
    """(BFLS's replay, its LM params): GTSAM's default Cholesky, or multifrontal QR where Cholesky
    stops (as the bench). fejgraph gets the same params."""
    for qr in (False, True):
        ref = replay(lambda: gtsam.BatchFixedLagSmoother(port.lag, lm_params(qr)), port.steps)
        if ref.completed:
            break
    return ref, lm_params(qr)


def short_port(name: str):
    """The port cut two updates after its first marginalization."""
    port = build_port(name, n_steps=LAG_STEPS + 3, lag_steps=LAG_STEPS)
    k_m = first_marginalization(port.steps, port.lag)
    assert k_m is not None, f"{name}: no marginalization within {LAG_STEPS + 3} steps at lag {LAG_STEPS}"
    port.steps = port.steps[:k_m + 2]
    return port, k_m


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=XFAIL[n]))
                                  if n in XFAIL else n for n in PORTS if n not in NO_BFLS])
def test_fej_equals_bfls_before_first_marginalization(name):
    port, k_m = short_port(name)
    ref, lm = bfls_reference(port)
    assert ref.completed, f"BFLS on {name}: {ref.status}"
    fej = replay(lambda: FixedLagSmoother(port.lag, lm), port.steps)
    assert fej.completed, f"fejgraph on {name}: {fej.status}"
    pre, _ = compare(ref, fej, port.steps, port.lag)
    assert len(fej.estimates) > k_m and pre <= TOL, f"{name}: max difference {pre:.3g} before marginalization"


def test_imu_x1_without_factor():
    """The example inserts X(1) at step 0 with no factor on it. fejgraph keeps it at its initial value
    and, from step 1 (where its first ImuFactor arrives) up to the first marginalization, gives BFLS's
    estimates on the same graph with X(1) inserted at step 1."""
    port, k_m = short_port("ImuFactorISAM2Example")
    deferred, _ = short_port("ImuFactorISAM2Example_X1deferred")
    x1 = gtsam.symbol("x", 1)
    assert port.steps[0].values.exists(x1) and not deferred.steps[0].values.exists(x1)
    ref, lm = bfls_reference(deferred)
    fej = replay(lambda: FixedLagSmoother(port.lag, lm), port.steps)
    assert fej.completed, fej.status
    assert fej.estimates[0].atPose3(x1).equals(port.steps[0].values.atPose3(x1), 1e-12)
    assert ref.completed, ref.status
    ref.estimates, fej.estimates = ref.estimates[1:], fej.estimates[1:]
    pre, _ = compare(ref, fej, port.steps[1:], port.lag)
    assert pre <= TOL, f"max difference {pre:.3g}"


@pytest.mark.parametrize("name", list(PORTS))
def test_every_new_key_has_a_timestamp(name):
    port = build_port(name, n_steps=6, lag_steps=LAG_STEPS)
    seen = set()
    for step in port.steps:
        new = set(step.values.keys())
        assert new <= set(step.stamps), f"{name}: new keys without a stamp"
        assert not new & seen, f"{name}: a key inserted twice"
        seen |= new
        for f in (step.factors.at(i) for i in range(step.factors.size())):
            assert set(f.keys()) <= seen, f"{name}: a factor on a key with no value yet"


def _pose2(z):
    return gtsam.Pose2(1.5 * z[0], 1.5 * z[1], z[2])


def _pose3(z):
    return gtsam.Pose3(gtsam.Rot3.Expmap(0.3 * z[:3]), 10 * z[3:])


@pytest.mark.parametrize("stem, ours, make, odom, tols", [
    ("Pose2ISAM2Example", loop_closure_pose2, _pose2, lambda z: z[:3], dict(xy_tol=0.8, theta_tol=25)),
    ("Pose3ISAM2Example", loop_closure_pose3, _pose3, _pose3, dict(xyz_tol=18, rot_tol=30)),
])
def test_loop_closure_is_the_examples(stem, ours, make, odom, tols):
    """On a full estimate (nothing marginalized) the windowed test returns the example's key."""
    ex = example_module(stem)
    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(40):
        est = gtsam.Values()
        for k in range(1, 7):
            est.insert(k, make(rng.normal(size=6)))
        z = odom(rng.normal(size=6))
        for key in range(1, 6):
            want = ex.determine_loop_closure(z, est, key, **tols)
            assert ours(z, est, key, range(1, key + 1), **tols) == want
            hits += want is not None
    assert hits > 0, "no loop closure exercised"


def test_ports_are_deterministic():
    a = build_port("CombinedImuFactorExample", n_steps=4, seed=7)
    b = build_port("CombinedImuFactorExample", n_steps=4, seed=7)
    c = build_port("CombinedImuFactorExample", n_steps=4, seed=8)
    assert all(sa.values.equals(sb.values, 0.0) for sa, sb in zip(a.steps, b.steps))
    assert not all(sa.values.equals(sc.values, 1e-9) for sa, sc in zip(a.steps, c.steps))
