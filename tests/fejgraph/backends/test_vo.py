"""The VO study's back end on our smoother (fejgraph.backends.vo.SmootherVoBackend): its covariance around the slide
(FEJ consistent and STANDARD not: tests/sims/test_vo_consistency.py)."""
from __future__ import annotations

import numpy as np
import pytest

from fejgraph.backends.vo import SmootherVoBackend
from fejgraph.blas_threads import limit_blas_threads
from fejgraph.variants import Variant
from sims.vo_room import VoRoomConfig, build_vo_room
from sims.vo_run import run_vo

limit_blas_threads(1)


@pytest.mark.parametrize("variant", [Variant.FEJ, Variant.STANDARD])
def test_vo_engine_covariance_before_the_slide_equals_the_one_after(variant, monkeypatch):
    """Under KEEP the covariance taken before marginalizing (reusing the window's factorization) is the one
    of the marginalized window: the same to round-off, and the estimates do not depend on it."""
    from fejgraph.covariance import recover_covariance
    ds = build_vo_room(VoRoomConfig(camera="stereo", duration_s=4.0, window=8), 0, 0)
    be = SmootherVoBackend(variant, ds.camera_model, False, window=6)
    after = []
    orig = be.covariance

    def both(key):
        C = orig(key)
        if be._cov is not None:
            after.append((C, recover_covariance(be.core, key)[0]))
        return C

    monkeypatch.setattr(be, "covariance", both)
    rec = run_vo(ds, be)
    assert len(after) >= len(rec) - 7
    for C, C_after in after:
        np.testing.assert_allclose(C, C_after, rtol=1e-7, atol=1e-12)
    plain = SmootherVoBackend(variant, ds.camera_model, False, window=6)
    monkeypatch.setattr(plain, "_covariance_before_slide", lambda: False)
    ref = run_vo(ds, plain)
    np.testing.assert_array_equal(rec.T_est, ref.T_est)
    np.testing.assert_allclose(rec.P, ref.P, rtol=1e-7, atol=1e-12)
