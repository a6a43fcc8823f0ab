"""The landmark-exit rules (fejgraph.backends.vo_landmark_exit) on short VO-room runs of the engine core."""
from __future__ import annotations

import pytest

from fejgraph.backends.vo_landmark_exit import LandmarkExitBackend
from fejgraph.landmarks import all_landmarks, landmarks_of
from fejgraph.variants import Variant
from sims.vo_run import run_vo
from tests.helpers.vo_room import WINDOW, small_stereo_room


@pytest.fixture
def ds():
    return small_stereo_room()


def test_track_end_marginalizes_landmarks_the_newest_pose_does_not_see(ds):
    be = LandmarkExitBackend(Variant.FEJ, ds.camera_model, False, WINDOW, "track-end")
    run_vo(ds, be)
    assert set(all_landmarks(be.core)) <= landmarks_of(be.core, [be.poses[-1]])
    keep = LandmarkExitBackend(Variant.FEJ, ds.camera_model, False, WINDOW, "last-observer")
    run_vo(ds, keep)
    assert not set(all_landmarks(keep.core)) <= landmarks_of(keep.core, [keep.poses[-1]])


def test_first_observer_puts_no_landmark_in_a_prior(ds):
    """A landmark leaves with its oldest observer, so marginal priors reach poses only; under
    last-observer (KEEP) they reach the landmarks of the marginalized pose."""
    def prior_landmarks(core):
        return {k for i in core.prior_slots for k in core.slot_keys[i] if core.dims[k] == 3}

    first = LandmarkExitBackend(Variant.STANDARD, ds.camera_model, False, WINDOW, "first-observer")
    last = LandmarkExitBackend(Variant.STANDARD, ds.camera_model, False, WINDOW, "last-observer")
    for be in (first, last):
        run_vo(ds, be)
    assert first.core.prior_slots and not prior_landmarks(first.core)
    assert prior_landmarks(last.core)
    with pytest.raises(ValueError, match="apply to fej and standard"):
        LandmarkExitBackend(Variant.FIXED, ds.camera_model, False, WINDOW, "track-end")
