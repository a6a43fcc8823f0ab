"""FIXED definitions (sims.vo_fixed), landmark-exit rules (sims.vo_landmark_exit) and the gauge-free
spurious-information recorder (sims.vo_spurious), on short VO-room runs of the engine core."""
from __future__ import annotations

import numpy as np
import pytest

from fejgraph.landmarks import all_landmarks, landmarks_of
from fejgraph.metrics import summarize_runs
from fejgraph.variants import Variant
from sims.vo_experiment import ExperimentError, make_vo_backend
from sims.vo_fixed import FixedBlanketPriorBackend, FixedRemovedBackend, fixed_backend
from sims.vo_landmark_exit import LandmarkExitBackend
from sims.vo_room import VoRoomConfig, build_vo_room
from sims.vo_run import SmootherVoBackend, run_vo
from sims.vo_spurious import SpuriousInfoBackend, world_axis_errors
from sims.vins_experiment import limit_blas_threads

limit_blas_threads(1)
WINDOW = 6


@pytest.fixture(scope="module")
def ds():
    return build_vo_room(VoRoomConfig(camera="stereo", duration_s=4.0, window=WINDOW), 3, 4)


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


def test_spurious_information_is_zero_for_fej_and_positive_for_standard(ds):
    S = {}
    for v in (Variant.FEJ, Variant.STANDARD):
        be = SpuriousInfoBackend(v, ds.camera_model, False, WINDOW, "track-end")
        run_vo(ds, be)
        S[v] = np.array([s for s in be.spurious if np.all(np.isfinite(s))])
        assert len(S[v]) > 5
    assert np.abs(S[Variant.FEJ]).max() < 1e-6 * np.abs(S[Variant.STANDARD]).max()
    assert S[Variant.STANDARD][-1, 3:].min() > 0  # rotation about every world axis looks observed


def test_world_axis_errors():
    T = np.tile(np.eye(4), (2, 1, 1))
    E = T.copy()
    E[1, :3, 3] = [0.0, 0.0, 0.5]
    c, s = np.cos(0.1), np.sin(0.1)
    E[1, :3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    dp, dth = world_axis_errors(E, T)
    np.testing.assert_allclose(dp[1], [0, 0, -0.5])
    np.testing.assert_allclose(dth[1], [0, 0, -0.1], atol=1e-12)


def test_unknown_options_are_refused(ds):
    with pytest.raises(ExperimentError, match="unknown landmark exit"):
        make_vo_backend(Variant.FEJ, ds.camera_model, False, WINDOW, landmark_exit="never")
    assert isinstance(make_vo_backend(Variant.FIXED, ds.camera_model, False, WINDOW,
                                      fixed_definition="blanket-prior"), FixedBlanketPriorBackend)
