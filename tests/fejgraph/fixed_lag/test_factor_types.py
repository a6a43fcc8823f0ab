"""The drop-in on every factor and value type of the gtsam wheel a fixed-lag user streams in
(``bench/audit_factor_types.py``): the same calls to ``gtsam.BatchFixedLagSmoother`` and
``fejgraph.FixedLagSmoother`` give the same estimates, covariances, typed getters, timestamps and
factor slots before the first marginalization, and estimates within one marginal standard deviation
of BFLS's after it; refused inputs raise a clear error."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from bench import audit_factor_types as audit
from fejgraph import FixedLagSmoother
from custom_factors.values import value_type
from fejgraph.errors import ConfigError

#: cases a dedicated test covers at this size already (test_engine_schur), slow here (the Schur path)
SLOW = ("Schur path",)
REFUSED = ("Constrained",)
CASES = [c for c in audit.CASES if not any(s in c.name for s in SLOW + REFUSED)]
STANDARD = [c for c in CASES if c.group in ("pose3", "imu", "vision", "user")][::3]


def _check(r: audit.Record) -> None:
    assert r.status == "ok", f"{r.name}: {r.status} at step {r.error_step}: {r.ours_error or r.gtsam_error}"
    assert r.steps == audit.N_STATES and r.marginalized
    assert r.pre < 1e-6, f"{r.name}: estimates differ from BFLS's by {r.pre:.2e} before marginalization"
    assert r.cov_pre < 1e-6, f"{r.name}: marginalCovariance differs from BFLS's by {r.cov_pre:.2e} (relative)"
    assert r.cov_all < 1e-6, f"{r.name}: some key's marginalCovariance differs by {r.cov_all:.2e} (relative)"
    assert r.finite
    assert r.post_sigma < 1.0, f"{r.name}: after marginalization {r.post_sigma:.2f} sigma from BFLS"
    assert not r.getters, f"{r.name}: {r.getters[:3]}"
    assert r.timestamps_ok and r.keys_ok and r.factors_ok


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_fej_equals_bfls_before_marginalization_and_stays_close(case):
    _check(audit.run_case(case, "fej"))


@pytest.mark.parametrize("case", STANDARD, ids=lambda c: c.name)
def test_standard_equals_bfls_before_marginalization(case):
    r = audit.run_case(case, "standard")
    _check(r)
    assert r.layout_post, "STANDARD folds no priors: GTSAM's slot layout throughout"


@pytest.mark.parametrize("case", [c for c in audit.CASES if any(s in c.name for s in REFUSED)], ids=lambda c: c.name)
def test_constrained_noise_refused_with_a_clear_error(case):
    """GTSAM's elimination takes hard constraints by QR; the FEJ core is least squares: refused, and the
    message names the factor, its keys and what to use instead."""
    st = case.build(np.random.default_rng(0))[0]
    ref = gtsam.BatchFixedLagSmoother(audit.LAG, audit.tight_lm())
    ref.update(st.graph, st.values, st.stamps)
    ours = FixedLagSmoother(audit.LAG, audit.tight_lm())
    with pytest.raises(ConfigError, match=r"PriorFactorPose2\) on x0: a constrained \(hard\) noise model.*Sigma"):
        ours.update(st.graph, st.values, st.stamps)
    assert ours.calculateEstimate().size() == 0 and not ours.timestamps()
    lock = FixedLagSmoother(audit.LAG, audit.tight_lm(), variant="lock")    # GTSAM's own class: accepted
    lock.update(st.graph, st.values, st.stamps)
    assert lock.calculateEstimate().equals(ref.calculateEstimate(), 1e-9)


@pytest.mark.parametrize("make, name", [
    (lambda: gtsam.SO3(gtsam.Rot3.Rz(0.3).matrix()), "SO3"),
    (lambda: gtsam.SO4(), "SO4"),
    (lambda: gtsam.SOn(3), "SOn"),
    (lambda: gtsam.PinholeCameraCal3_S2(gtsam.Pose3(), gtsam.Cal3_S2()), "PinholeCameraCal3_S2"),
    (lambda: gtsam.PinholeCameraCal3Bundler(), "PinholeCameraCal3Bundler"),
    (lambda: gtsam.PinholePoseCal3_S2(), "PinholePoseCal3_S2"),
    (lambda: gtsam.ExtendedPose3d(), "ExtendedPose3d"),
    (lambda: gtsam.Se23(), "Se23"),
    (lambda: gtsam.Gal3(), "Gal3"),
    (lambda: gtsam.OrientedPlane3(), "OrientedPlane3"),
    (lambda: gtsam.EssentialMatrix(gtsam.Rot3(), gtsam.Unit3()), "EssentialMatrix"),
])
def test_templated_types_get_their_accessor_name(make, name):
    """GTSAM's templated types (``SO<3>``, ``PinholeCamera<Cal3_S2>``, ``ExtendedPose3<2>``) are named by
    their ``Values`` accessor, so typed getters and ``calculateEstimate(key)`` work on them."""
    v = gtsam.Values()
    v.insert(7, make())
    assert value_type(v, 7, v.dims()[7]) == name
    sm = FixedLagSmoother(1.0)
    sm.update(None, v, {7: 0.0})
    x = getattr(sm, f"calculateEstimate{name}")(7)
    assert type(x) is type(getattr(v, f"at{name}")(7))
    assert type(sm.calculateEstimate(7)) is type(x)
