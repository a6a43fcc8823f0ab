"""The FIXED definitions (fejgraph.backends.vo_fixed) on short VO-room runs of the engine core."""
from __future__ import annotations

import numpy as np
import pytest

from fejgraph.backends.vo import SmootherVoBackend
from fejgraph.backends.vo_fixed import FixedRemovedBackend, fixed_backend
from fejgraph.landmarks import landmarks_of
from fejgraph.metrics import summarize_runs
from fejgraph.variants import Variant
from sims.vo_run import run_vo
from tests.helpers.vo_room import WINDOW, small_stereo_room


@pytest.fixture
def ds():
    return small_stereo_room()


def test_removed_holds_old_poses_fixed_with_their_measurements(ds):
    be = FixedRemovedBackend(ds.camera_model, False, WINDOW)
    rec = run_vo(ds, be)
    core = be.core
    frozen_poses = sorted(k for k in core.frozen if core.dims[k] == 6)
    assert frozen_poses, "no removed pose kept as a constant"
    active_lms = {k for k in core.keys() if k not in core.frozen and core.dims[k] == 3}
    for p in frozen_poses:
        seen = landmarks_of(core, [p])
        assert seen and seen <= active_lms  # a constant stays only while it observes an active landmark
    assert len(be.poses) == WINDOW and not any(p in core.frozen for p in be.poses)
    # no prior: the constants carry the gauge, every factor is a measurement
    assert not core.prior_slots
    assert np.all(np.isfinite(rec.P)) and summarize_runs([rec])["rmse_pos_m"] < 0.5


def test_blanket_prior_freezes_x_R_but_keeps_its_uncertainty(ds):
    recs = {}
    for name in ("blanket", "blanket-prior"):
        be = fixed_backend(name, ds.camera_model, False, WINDOW)
        recs[name] = run_vo(ds, be)
        if name == "blanket-prior":
            core = be.core
            assert core.frozen and core.prior_slots  # x_R frozen, prior kept
            before = {k: np.asarray(core.values.atPoint3(k)) for k in core.frozen}
            core.optimize()
            for k, v in before.items():
                np.testing.assert_array_equal(np.asarray(core.values.atPoint3(k)), v)
    fej = run_vo(ds, SmootherVoBackend(Variant.FEJ, ds.camera_model, False, WINDOW))
    tr = {n: np.trace(r.P[-1][3:, 3:]) for n, r in recs.items()}
    # the frozen states' uncertainty: blanket's covariance is far smaller than FEJ's, blanket-prior's is not
    assert tr["blanket"] < 0.5 * np.trace(fej.P[-1][3:, 3:])
    assert tr["blanket-prior"] > 0.5 * np.trace(fej.P[-1][3:, 3:])
