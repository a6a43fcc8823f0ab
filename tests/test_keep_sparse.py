"""KEEP with deferred pose elimination (fejgraph.keep_sparse) against KEEP's dense prior: same information."""
from __future__ import annotations

import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from fejgraph.keep_sparse import enable, enabled, is_linear_row, retired_keys
from fejgraph.policies import discard_landmarks, keep_marginalize, landmark_observers
from fejgraph.smoother import SmootherParams
from fejgraph.state import POINT
from fejgraph.variants import Variant
from tests.test_smoother import build, stereo_problem

TIGHT = SmootherParams(max_iterations=50, relative_tol=0.0, absolute_tol=0.0)


def _pair(variant, n_poses=9, n_points=60):
    poses, pts, obs, kern = stereo_problem(n_poses=n_poses, n_points=n_points, seed=3)
    # short tracks: landmark j seen by poses j % n .. j % n + 3, so landmarks leave with their last pose
    obs = [(i, j, z) for i, j, z in obs if 0 <= i - j % (n_poses - 3) <= 3]
    sms = []
    for _ in range(2):
        sm = build(variant, poses, pts, obs, kern)
        sm.params = TIGHT
        sm.optimize()
        sms.append(sm)
    return sms


def _observed(sm):
    window = [k for k in sm.keys() if sm.state.kind(k) == "Pose3"]
    return set(landmark_observers(sm, window))


@pytest.mark.parametrize("variant", [Variant.FEJ, Variant.STANDARD])
def test_same_information_and_estimates_as_dense_keep(variant):
    dense, sparse = _pair(variant)
    for i in range(4):
        keep_marginalize(dense, [X(i)], sparse=False)
        keep_marginalize(sparse, [X(i)], sparse=True)
    assert set(dense.marginalized) <= set(sparse.marginalized)
    # the dense prior spans landmarks; the sparse window has no landmark in any prior
    assert any(sparse.state.kind(k) == POINT for k in dense.priors[-1].keys)
    assert not any(sparse.state.kind(k) == POINT for p in sparse.priors for k in p.keys)
    # every retired vector still reaches a landmark some window pose observes
    live = _observed(sparse)
    rows = [g for g in sparse.groups.values() if is_linear_row(g.kernel) and len(g)]
    assert rows and 0 < len(retired_keys(sparse)) < 4   # a retired vector left with its landmarks
    assert len(sparse.marginalized) > 4                   # and landmarks were marginalized
    for d in retired_keys(sparse):
        assert any(set(g.keys[g.keys[:, 0] == d, 1].tolist()) & live for g in rows)
    # the same first estimates, the same marginal covariances before any step
    for k in dense.keys():
        assert sparse.exists(k)
        fe_d, fe_s = dense.state.first_estimate(k), sparse.state.first_estimate(k)
        assert (fe_d is None) == (fe_s is None)
        if fe_d is not None:
            np.testing.assert_array_equal(fe_d, fe_s)
    for i in range(4, 9):
        P_d, P_s = dense.covariance(X(i)), sparse.covariance(X(i))
        np.testing.assert_allclose(P_s, P_d, rtol=1e-8, atol=1e-12 * np.abs(P_d).max())
    # converged, the same estimates
    dense.optimize()
    sparse.optimize()
    for i in range(4, 9):
        np.testing.assert_allclose(sparse.estimate(X(i)).matrix(), dense.estimate(X(i)).matrix(), atol=1e-9)
    for k in dense.keys():
        if dense.state.kind(k) == POINT:
            np.testing.assert_allclose(sparse.estimate(k), dense.estimate(k), atol=1e-8)


def test_landmarks_on_retired_rows_are_tied():
    dense, sparse = _pair(Variant.FEJ)
    enable(sparse)
    keep_marginalize(sparse, [X(0)])
    keep_marginalize(dense, [X(0)])  # not enabled: eliminated at once
    assert enabled(sparse) and not enabled(dense) and not retired_keys(dense)
    tied = {int(k) for g in sparse.groups.values() if is_linear_row(g.kernel) for k in g.keys[:, 1]}
    assert tied
    with pytest.raises(ValueError, match="tied to a prior"):
        discard_landmarks(sparse, [sorted(tied)[0]])


def test_fixed_marginalizes_at_once():
    _, sm = _pair(Variant.FIXED)
    keep_marginalize(sm, [X(0)], sparse=True)
    assert not retired_keys(sm) and not sm.exists(X(0))
    assert not any(is_linear_row(g.kernel) for g in sm.groups.values())
