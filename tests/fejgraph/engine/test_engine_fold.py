"""Folding marginal priors (``Smoother.fold_priors``, FEJ): an older prior whose keys a new prior holds,
all of a vector-space type, is added into the new one. On a vector space a linear factor is the
same function of ``x`` whatever its anchor, so the window's error and its estimates do not change;
the priors stop piling up. Priors on a curved key (a pose) are never folded."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fejgraph.fixed_lag import FixedLagSmoother
from sims.gtsam_ports import build_port, values_difference
from sims.gtsam_ports.saved import decode_values, encode_values


def _lm() -> gtsam.LevenbergMarquardtParams:
    lm = gtsam.LevenbergMarquardtParams()
    lm.setRelativeErrorTol(1e-10)
    lm.setAbsoluteErrorTol(1e-10)
    return lm


def _run(port, fold: bool):
    s = FixedLagSmoother(port.lag, _lm())
    s.core.fold_priors = fold
    errors, estimates, n_priors = [], [], []
    for step in port.steps:
        res = s.update(step.factors, step.values, step.stamps)
        errors.append(res.getError())
        estimates.append(s.calculateEstimate())
        n_priors.append(len(s.core.prior_slots))
    return np.asarray(errors), estimates, n_priors, s


def test_landmark_priors_fold_without_changing_the_estimate():
    port = build_port("VisualISAM2Example", n_steps=24, lag_steps=4)
    e_on, x_on, n_on, s_on = _run(port, True)
    e_off, x_off, n_off, _ = _run(port, False)
    assert max(n_on) == 1                      # one prior on the landmarks, however many marginalizations
    assert n_off[-1] > 10                      # without folding they pile up
    np.testing.assert_allclose(e_on, e_off, rtol=1e-9, atol=1e-12)
    assert max(values_difference(a, b) for a, b in zip(x_on, x_off)) < 1e-9
    # the folded prior is one factor, in GTSAM's slot layout, reported as a marginal factor
    (slot,) = s_on.core.prior_slots
    assert isinstance(s_on.getFactors().at(slot), gtsam.LinearContainerFactor)


def test_pose_priors_are_not_folded():
    port = build_port("Pose2ISAM2Example", n_steps=30, lag_steps=4)
    e_on, x_on, n_on, _ = _run(port, True)
    e_off, x_off, n_off, _ = _run(port, False)
    assert n_on == n_off
    assert np.array_equal(e_on, e_off)
    assert max(values_difference(a, b) for a, b in zip(x_on, x_off)) == 0.0


@pytest.mark.parametrize("value", [gtsam.Pose2(1, 2, 0.3), gtsam.Pose3(gtsam.Rot3.Rz(0.2), np.array([1, 2, 3.0])),
                                   np.array([1.0, 2.0, 3.0]), gtsam.imuBias.ConstantBias(np.ones(3), np.zeros(3))],
                         ids=["Pose2", "Pose3", "Point3", "ConstantBias"])
def test_saved_estimates_round_trip(value):
    v = gtsam.Values()
    v.insert(7, value)
    back = decode_values(encode_values(v))
    assert values_difference(v, back) < 1e-15
