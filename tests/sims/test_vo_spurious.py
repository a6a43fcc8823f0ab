"""The gauge-free spurious-information recorder (sims.vo_spurious) on short VO-room runs of the engine core."""
from __future__ import annotations

import numpy as np
import pytest

from fejgraph.variants import Variant
from sims.vo_run import run_vo
from sims.vo_spurious import SpuriousInfoBackend, world_axis_errors
from tests.helpers.vo_room import WINDOW, small_stereo_room


@pytest.fixture
def ds():
    return small_stereo_room()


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
