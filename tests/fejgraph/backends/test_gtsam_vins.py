"""The LOCK back ends' window (fejgraph.backends.gtsam_vins) against our smoother's shifting window, on a
short seeded run of the built-in trajectory."""
from __future__ import annotations

import pytest

from custom_factors.imu import ImuKeys
from fejgraph.backends.gtsam_vins import LockBatchVinsBackend, LockIncrementalVinsBackend
from fejgraph.backends.vins import SmootherVinsBackend, VinsCamera, WindowSchedule
from sims.vins_run import run_vins
from tests.helpers.vins import short_vins_run


@pytest.fixture
def short_ds():
    return short_vins_run()


class Recorder:
    """Wraps a back end and records, after each step, which of the clones so far are active."""

    def __init__(self, backend):
        self.b, self.active, self.k = backend, [], -1

    def step(self, k, *a):
        ms = self.b.step(k, *a)
        self.active.append(tuple(i for i in range(k + 1) if self.b.is_active(ImuKeys.at(i).pose)))
        return ms

    def __getattr__(self, name):
        return getattr(self.b, name)


@pytest.mark.parametrize("n", [1, 3])
def test_lock_window_matches_the_shifting_window(short_ds, n):
    sched = WindowSchedule(4, n)
    cam = VinsCamera.from_dataset(short_ds)
    ours = Recorder(SmootherVinsBackend("fej", "keep", cam, sched))
    run_vins(short_ds, ours)
    for lock in (LockBatchVinsBackend(cam, sched), LockIncrementalVinsBackend(cam, sched)):
        rec = Recorder(lock)
        run_vins(short_ds, rec)
        assert rec.active == ours.active
    sizes = [len(a) for a in ours.active]
    assert max(sizes) == 4 + n - 1 and sizes[-1] >= 4  # window + N clones optimized, N marginalized at once
