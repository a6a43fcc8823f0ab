"""FEJ on keys whose tangent basis depends on the point (Unit3, OrientedPlane3, EssentialMatrix): the
step is retracted, and the marginal prior anchored, in the first estimate's chart (engine.first_chart)."""
import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from bench import audit_factor_types as audit
from fejgraph.engine.first_chart import anchor_at_first, retract_in_first_chart


def test_retraction_in_the_first_estimates_chart():
    # first estimate and estimate on either side of a basis change of Unit3 (smallest component x vs y)
    u_bar, u = gtsam.Unit3(np.array([0.10, 0.11, 1.0])), gtsam.Unit3(np.array([0.12, 0.09, 1.0]))
    first, values = gtsam.Values(), gtsam.Values()
    first.insert(L(0), u_bar)
    values.insert(L(0), u)
    values.insert(X(0), gtsam.Pose2(1.0, 2.0, 0.3))
    dx = gtsam.VectorValues()
    dx.insert(L(0), np.array([0.01, -0.02]))
    dx.insert(X(0), np.array([0.1, 0.0, 0.05]))
    out = retract_in_first_chart(values, dx, first, [L(0)])
    expect = u_bar.retract(u_bar.localCoordinates(u) + np.array([0.01, -0.02]))
    assert out.atUnit3(L(0)).equals(expect, 1e-12)
    assert not out.atUnit3(L(0)).equals(u.retract(np.array([0.01, -0.02])), 1e-6)   # the estimate's chart differs
    assert out.atPose2(X(0)).equals(gtsam.Pose2(1.0, 2.0, 0.3).retract(np.array([0.1, 0.0, 0.05])), 1e-12)


def test_prior_anchored_at_the_first_estimate_is_the_same_function_of_the_step():
    """Re-anchored at x_bar, the prior's error at x_a is unchanged, and linearized at x_a (steps in x_bar's
    chart) it is the original linear factor f(dx)."""
    u_bar, u_a = gtsam.Unit3(np.array([0.0, 0.05, 1.0])), gtsam.Unit3(np.array([0.03, -0.02, 1.0]))
    first, xa = gtsam.Values(), gtsam.Values()
    first.insert(L(0), u_bar)
    xa.insert(L(0), u_a)
    xa.insert(X(0), gtsam.Pose2(1.0, 0.0, 0.2))
    rng = np.random.default_rng(3)
    J = rng.normal(size=(6, 5))
    G, g = J.T @ J, rng.normal(size=5)
    f = gtsam.HessianFactor(L(0), X(0), G[:2, :2], G[:2, 2:], g[:2], G[2:, 2:], g[2:], 4.0)
    old = gtsam.LinearContainerFactor(f, xa)
    new = anchor_at_first(old, xa, first, {L(0)})
    assert abs(new.error(xa) - old.error(xa)) < 1e-12
    lin = gtsam.HessianFactor(new.linearize(xa))
    assert list(lin.keys()) == list(f.keys())
    np.testing.assert_allclose(lin.augmentedInformation(), f.augmentedInformation(), atol=1e-10)


def test_oriented_plane_fej_agrees_with_gtsams_smoother_after_marginalization():
    """The audit's OrientedPlane3Factor case: its plane normal (0, 0, -1) sits on a basis change of Unit3.
    With the step in the estimate's chart FEJ ended 0.17 sigma from BatchFixedLagSmoother; in the first
    estimate's chart (as BFLS keeps a linearized key's delta) it agrees at second order."""
    case = next(c for c in audit.CASES if c.name.startswith("OrientedPlane3Factor"))
    r = audit.run_case(case, "fej")
    assert r.status == "ok" and r.marginalized
    assert r.post_sigma < 1e-2, f"{r.post_sigma:.3g} sigma from BFLS"
