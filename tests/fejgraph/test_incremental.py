"""``fejgraph.incremental``: FEJ on iSAM2 (Jacobians at the first estimates through iSAM2's fixed
variables, residuals re-evaluated at the current estimate by refreshed factors)."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fejgraph.fixed_lag import FixedLagSmoother
from fejgraph.incremental import IncrementalFEJSmoother, refreshed_factor
from sims.gtsam_ports import build_port, first_marginalization, values_difference


def _isam2(port, threshold=0.0, skip=1) -> gtsam.ISAM2Params:
    p = port.isam2_params()
    p.setRelinearizeThreshold(threshold)
    p.relinearizeSkip = skip
    return p


def _lm() -> gtsam.LevenbergMarquardtParams:
    lm = gtsam.LevenbergMarquardtParams()
    lm.setRelativeErrorTol(1e-12)
    lm.setAbsoluteErrorTol(1e-12)
    return lm


def _numerical_jacobian(f, at: gtsam.Values, keys, dims, h=1e-6) -> np.ndarray:
    cols = []
    for k in keys:
        for i in range(dims[k]):
            vv = [gtsam.VectorValues(), gtsam.VectorValues()]
            for kk in keys:
                for j, s in enumerate((h, -h)):
                    d = np.zeros(dims[kk])
                    if kk == k:
                        d[i] = s
                    vv[j].insert(kk, d)
            cols.append((f.whitenedError(at.retract(vv[0])) - f.whitenedError(at.retract(vv[1]))) / (2 * h))
    return np.column_stack(cols)


def test_refreshed_factor_jacobian_at_theta_residual_at_current():
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1, 0.2, 0.05]))
    f = gtsam.BetweenFactorPose2(1, 2, gtsam.Pose2(1.0, 0.2, 0.4), noise)
    theta = gtsam.Values()                     # key 1 at its first estimate, key 2 at its linearization point
    theta.insert(1, gtsam.Pose2(0.1, -0.2, 0.3))
    theta.insert(2, gtsam.Pose2(1.2, 0.3, 0.9))
    current = gtsam.Values()
    current.insert(1, gtsam.Pose2(0.3, 0.1, -0.2))   # the estimate of key 1 has moved far from it
    dims = {1: 3, 2: 3}
    w = refreshed_factor(f, current, dims)
    lin = gtsam.JacobianFactor(w.linearize(theta)).augmentedJacobian()
    A, b = lin[:, :-1], lin[:, -1]
    np.testing.assert_allclose(A, _numerical_jacobian(f, theta, [1, 2], dims), atol=1e-6)
    xc = gtsam.Values(theta)
    xc.update(current)
    A_current = _numerical_jacobian(f, xc, [1, 2], dims)
    assert np.abs(A - A_current).max() > 1e-2             # the Jacobian is not the one at the estimate
    d = theta.localCoordinates(xc)
    e_model = A @ np.concatenate([d.at(1), d.at(2)]) - b  # the linear model at x_c ...
    np.testing.assert_allclose(e_model, f.whitenedError(xc), atol=1e-12)   # ... is the residual at x_c


def _replay(smoother, steps):
    out = []
    for st in steps:
        smoother.update(st.factors, st.values, st.stamps)
        out.append(smoother.calculateEstimate())
    return out


def test_first_estimates_are_engine_rule_and_never_move():
    port = build_port("Pose3ISAM2Example", n_steps=12, lag_steps=6)
    eng = FixedLagSmoother(port.lag, _lm())
    inc = IncrementalFEJSmoother(port.lag, _isam2(port), iterations=8)   # converged to 1e-11 before marginalizing
    before = None
    for k, st in enumerate(port.steps):
        eng.update(st.factors, st.values, st.stamps)
        inc.update(st.factors, st.values, st.stamps)
        fe = inc.first_estimates()
        assert sorted(fe.keys()) == sorted(eng.core.first.keys()), k
        if before is not None:                  # iSAM2's fixed variables: theta never moves again
            kept = [key for key in before.keys() if fe.exists(key)]
            assert kept
            assert all(np.array_equal(before.atPose3(key).matrix(), fe.atPose3(key).matrix()) for key in kept)
        if fe.size():
            before = fe
        if k <= first_marginalization(port.steps, port.lag) + 1:
            # the first two marginalizations: both estimators agree to 2e-6 there, so do the first estimates
            common = list(fe.keys())
            if common:
                d = eng.core.first.extract(common).localCoordinates(fe.extract(common)).vector()
                assert np.abs(d).max() < 1e-5, k
    assert before is not None and before.size() == 4


def test_refresh_puts_the_residual_at_the_estimate():
    port = build_port("Pose3ISAM2Example", n_steps=12, lag_steps=6)
    gaps = {}
    for refresh in (None, 0.0):
        s = IncrementalFEJSmoother(port.lag, _isam2(port), refresh=refresh, iterations=8)
        _replay(s, port.steps)
        gaps[refresh] = s.residual_gap()
    # no refresh: iSAM2 extrapolates the residual of the factors on fixed keys linearly (measured 6e-3);
    # refreshed: what is left is the last Gauss-Newton step's nonlinearity
    assert gaps[None].gap > 1e-4
    assert gaps[0.0].gap < 1e-6
    assert gaps[0.0].factors == gaps[None].factors > 0


def test_agrees_with_engine_fej_on_pose2_chain():
    """Before the first marginalization both solve the same batch problem; after it they differ by
    the engine's LM stopping short of FEJ's Gauss-Newton fixed point (measured 5e-5 on this chain)."""
    port = build_port("Pose2ISAM2Example", n_steps=20, lag_steps=6)
    ref = _replay(FixedLagSmoother(port.lag, _lm()), port.steps)
    est = _replay(IncrementalFEJSmoother(port.lag, _isam2(port), iterations=4), port.steps)
    k_m = first_marginalization(port.steps, port.lag)
    pre = max(values_difference(ref[k], est[k]) for k in range(k_m + 1))
    post = max(values_difference(ref[k], est[k]) for k in range(k_m + 1, len(ref)))
    assert pre < 1e-8
    assert post < 1e-3


@pytest.mark.parametrize("kwargs", [dict(iterations=0), dict(iterations=1.5), dict(refresh=-1.0),
                                    dict(refresh="x"), dict(smootherLag=-1.0)])
def test_bad_settings_raise(kwargs):
    args = dict(smootherLag=2.0)
    args.update(kwargs)
    with pytest.raises(ValueError):
        IncrementalFEJSmoother(**args)


def test_information_keeps_the_unobservable_directions():
    """Pose3 chain with a weak gauge (sigma 1000): iSAM2's FEJ system holds along translation and
    rotation only what the gauge gives (as BATCH: ~1e-11 of the mean information), STANDARD's 4e4
    times more (measured 5.9e-7 at step 12)."""
    from sims.incremental_nullspace import nullspace_check
    res = nullspace_check("Pose3ISAM2Example", n_steps=12, lag_steps=6, gauge_sigma=1000.0)
    floor = res["BATCH (floor)"].max()
    assert res["inc FEJ thr0 x3"].max() < 2 * floor
    assert res["IFLS"].max() < 2 * floor              # iSAM2's fixed variables: consistent as it is
    assert res["engine STANDARD"][-1] > 1e3 * res["inc FEJ thr0 x3"][-1]
