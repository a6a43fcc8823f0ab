"""Estimator variant -> back end (fejgraph.backends.factory)."""
from __future__ import annotations

import sys

import pytest

from fejgraph.backends import gtsam_vo
from fejgraph.backends.factory import BackendError, check_vo_backends, make_vo_backend
from fejgraph.backends.measurements import CameraModel
from fejgraph.backends.vo import SmootherVoBackend
from fejgraph.backends.vo_fixed import FixedBlanketPriorBackend, FixedRemovedBackend
from fejgraph.backends.gtsam_vins import LockBatchVinsBackend, LockIncrementalVinsBackend
from fejgraph.backends.vins import SmootherVinsBackend, VinsCamera, WindowSchedule
from fejgraph.backends.vo_landmark_exit import LandmarkExitBackend
from fejgraph.variants import Variant
from tests.helpers.vins import short_vins_run

CAM = CameraModel()


@pytest.mark.parametrize("variant, kw, cls", [
    (Variant.FEJ, {}, SmootherVoBackend), (Variant.STANDARD, {}, SmootherVoBackend),
    (Variant.FIXED, {}, SmootherVoBackend), (Variant.BATCH, {}, gtsam_vo.LmBatchBackend),
    (Variant.BATCH, {"batch_backend": "isam2"}, gtsam_vo.Isam2BatchBackend),
    (Variant.BATCH, {"batch_backend": "smoother"}, SmootherVoBackend),
    (Variant.LOCK_BATCH, {}, gtsam_vo.LockBatchBackend), (Variant.LOCK_INCREMENTAL, {}, gtsam_vo.LockIncrementalBackend),
    (Variant.FIXED, {"fixed_definition": "blanket-prior"}, FixedBlanketPriorBackend),
    (Variant.FIXED, {"fixed_definition": "removed"}, FixedRemovedBackend),
    (Variant.STANDARD, {"landmark_exit": "track-end"}, LandmarkExitBackend),
])
def test_each_variant_gets_its_back_end(variant, kw, cls):
    be = make_vo_backend(variant, CAM, False, 6, **kw)
    assert type(be) is cls
    if isinstance(be, SmootherVoBackend):
        assert be.variant is variant and be.window == (None if variant is Variant.BATCH else 6)


def test_unknown_options_are_refused():
    with pytest.raises(BackendError, match="unknown landmark exit"):
        make_vo_backend(Variant.FEJ, CAM, False, 6, landmark_exit="never")
    with pytest.raises(BackendError, match="unknown FIXED definition .never."):
        make_vo_backend(Variant.FIXED, CAM, False, 6, fixed_definition="never")
    with pytest.raises(BackendError, match="batch_backend must be one of"):
        make_vo_backend(Variant.BATCH, CAM, False, 6, batch_backend="ceres")


def test_without_gtsams_back_ends_only_ours_are_built(monkeypatch):
    monkeypatch.setitem(sys.modules, "fejgraph.backends.gtsam_vo", None)  # import now fails
    for v, batch in ((Variant.LOCK_BATCH, "lm"), (Variant.LOCK_INCREMENTAL, "lm"), (Variant.BATCH, "lm"),
                     (Variant.BATCH, "isam2")):
        with pytest.raises(BackendError, match=r"\(fejgraph.backends.gtsam_vo\) cannot be imported"):
            make_vo_backend(v, CAM, False, 40, batch)
    with pytest.raises(BackendError, match="gtsam_vo"):
        check_vo_backends(["fej", "lock-batch"], "smoother")
    assert check_vo_backends(["fej", "batch"], "smoother") == "smoother"
    for v in (Variant.FEJ, Variant.BATCH):
        assert type(make_vo_backend(v, CAM, False, 40, "smoother")) is SmootherVoBackend


def test_one_vins_factory_maps_every_variant_to_its_back_end():
    """``make_vins_backend`` (the study's and the EuRoC kit's factory): each variant its class; our
    smoother's ended-tracks default is the back end's; an unknown name is refused by name."""
    from fejgraph.backends.factory import make_vins_backend
    from fejgraph.backends.gtsam_vins import Isam2BatchVinsBackend
    from fejgraph.backends.vins import DEFAULT_ENDED_TRACKS

    cam, sched = VinsCamera.from_dataset(short_vins_run()), WindowSchedule(4, 1)
    for name in ("fej", "standard", "fixed"):
        be = make_vins_backend(name, "keep", cam, sched)
        assert isinstance(be, SmootherVinsBackend) and be.variant is Variant.parse(name)
        assert be.ended_tracks == DEFAULT_ENDED_TRACKS and be.policy.value == "keep"
    assert make_vins_backend(Variant.FEJ, "drop", cam, sched, ended_tracks="remain").ended_tracks == "remain"
    assert type(make_vins_backend("lock-batch", "keep", cam, sched)) is LockBatchVinsBackend
    assert type(make_vins_backend("lock-incremental", "keep", cam, sched)) is LockIncrementalVinsBackend
    assert type(make_vins_backend("batch", "keep", cam, sched)) is Isam2BatchVinsBackend
    with pytest.raises(ValueError, match="'cklam-batch'"):
        make_vins_backend("cklam-batch", "keep", cam, sched)
