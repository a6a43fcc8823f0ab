"""Our smoother as a VINS back end (fejgraph.backends.vins.SmootherVinsBackend): every policy, FEJ against
STANDARD, on short seeded runs of the built-in trajectory."""
from __future__ import annotations

import numpy as np
import pytest

from fejgraph.backends.vins import SmootherVinsBackend, VinsCamera, WindowSchedule
from fejgraph.metrics import summarize_runs
from sims.trajectory import SplineTrajectory
from sims.vins import VinsSimConfig, build_vins_sim
from sims.vins_run import run_vins
from tests.helpers.vins import short_vins_run


@pytest.fixture
def short_ds():
    return short_vins_run()


def resting_trajectory(move_s: float = 2.0, brake_s: float = 1.5, rest_s: float = 2.5) -> SplineTrajectory:
    """The built-in path, braked linearly to a stop, then at rest (like the end of the Gore file)."""
    base = SplineTrajectory.builtin(duration_s=move_s + brake_s + 1.0)
    t = np.arange(0.0, move_s + brake_s + rest_s, 0.02)
    u = np.clip(t - move_s, 0.0, brake_s)
    s = np.minimum(t, move_s) + u - u**2 / (2 * brake_s)
    R, p = base.pose(np.maximum(s, base.start))
    return SplineTrajectory.from_poses(t, R, p)


def test_cklam_with_one_clone_runs_exactly_as_drop(short_ds):
    cam = VinsCamera.from_dataset(short_ds)
    recs = [run_vins(short_ds, SmootherVinsBackend("fej", p, cam, WindowSchedule(4, 1))) for p in ("drop", "cklam")]
    np.testing.assert_array_equal(recs[0].T_est, recs[1].T_est)
    np.testing.assert_array_equal(recs[0].P, recs[1].P)
    assert recs[1].extras["backend_duplicates"] == 0


@pytest.mark.parametrize("policy", ["keep", "drop", "marg", "cklam"])
def test_every_policy_completes_a_run_that_comes_to_rest(policy):
    """The platform brakes and rests: no parallax for new features, degenerate landmarks are dropped."""
    traj = resting_trajectory()
    ds = build_vins_sim(traj, VinsSimConfig(min_features=30), map_seed=8, noise_seed=9)
    speed = np.linalg.norm(ds.v_world, axis=1)
    assert speed[-15:].max() < 1e-6 and speed[:10].min() > 1.0  # the last 1.5 s: every clone of the window at rest
    rec = run_vins(ds, SmootherVinsBackend("fej", policy, VinsCamera.from_dataset(ds), WindowSchedule(4, 3)))
    assert len(rec) == ds.num_frames and np.all(np.isfinite(rec.P)) and np.all(np.isfinite(rec.T_est))
    s = summarize_runs([rec])
    assert s["rmse_pos_m"] < 0.5 and s["rmse_rot_deg"] < 3.0


@pytest.mark.slow
def test_keep_without_fej_is_far_less_consistent():
    """Chen et al. Table 1: KEEP's ANEES explodes without FEJ; with FEJ it stays near 3."""
    traj = SplineTrajectory.builtin(duration_s=21.0)
    ds = build_vins_sim(traj, VinsSimConfig(duration_s=20.0), map_seed=1, noise_seed=2)
    cam = VinsCamera.from_dataset(ds)
    s = {fej: summarize_runs([run_vins(ds, SmootherVinsBackend("fej" if fej else "standard", "keep", cam, WindowSchedule(10, 1)))])
         for fej in (True, False)}
    assert s[True]["anees_rot"] < 6 and s[True]["anees_pos"] < 6
    assert s[False]["anees_rot"] > 5 * s[True]["anees_rot"]
    assert s[False]["rmse_rot_deg"] > 1.5 * s[True]["rmse_rot_deg"]
