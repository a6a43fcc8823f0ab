"""The study back ends on the estimator core (``core="engine"``: sims.vo_run.EngineVoBackend,
sims.vins_run.EngineVinsBackend): the same estimates as the batched-kernel smoother where both converge,
and the studies' properties (FEJ consistent, STANDARD not; CKLAM with one clone is DROP; every policy
through a run that comes to rest)."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fejgraph.metrics import summarize_runs
from fejgraph.smoother import SmootherParams
from fejgraph.variants import Variant
from sims.vins import VinsSimConfig, build_vins_sim
from sims.vins_experiment import limit_blas_threads
from sims.vins_run import EngineVinsBackend, VinsCamera, WindowSchedule, run_vins
from sims.vo_experiment import vo_task
from sims.vo_room import VoRoomConfig, build_vo_room
from sims.vo_run import EngineVoBackend, SmootherVoBackend, run_vo
from test_vins_run import resting_trajectory

limit_blas_threads(1)
TIGHT = SmootherParams(max_iterations=100, relative_tol=1e-12, absolute_tol=1e-14)


@pytest.mark.parametrize("camera", ["stereo", "mono"])
def test_vo_engine_batch_equals_kernel_smoother_batch(camera):
    """Without marginalization and converged (LM to 1e-12), both cores reach the same estimates and
    covariances: the same factors, noise models and gauge. (Once FEJ marginalizes, LM's stopping point
    depends on its damping path, lambda I here against lambda diag(H) there, since the FEJ linear
    system is not the cost's gradient; the policies are checked in test_policies_engine.py.)"""
    ds = build_vo_room(VoRoomConfig(camera=camera, duration_s=4.0, window=8), 0, 0)
    a, b = (run_vo(ds, B(Variant.BATCH, ds.camera_model, camera == "mono", None, params=TIGHT))
            for B in (SmootherVoBackend, EngineVoBackend))
    assert len(a) == len(b) == ds.n_frames
    dx = max(np.linalg.norm(gtsam.Pose3(a.T_est[k]).localCoordinates(gtsam.Pose3(b.T_est[k]))) for k in range(len(a)))
    dP = max(np.abs(a.P[k] - b.P[k]).max() / np.abs(a.P[k]).max() for k in range(len(a)))
    assert dx < 1e-5 and dP < 1e-5, (dx, dP)


def test_vo_engine_standard_far_less_consistent_than_fej():
    out = vo_task(0, 0, 0, camera="stereo", duration_s=20.0, variants=["fej", "standard"], window=8, core="engine")
    for name, rec in out.items():
        assert not hasattr(rec, "traceback"), f"{name} failed: {getattr(rec, 'error', rec)}"
    fej, std = summarize_runs([out["fej"]]), summarize_runs([out["standard"]])
    assert np.isfinite(fej["anees"]) and fej["anees"] < 15.0
    assert std["anees"] > 5.0 * fej["anees"] and std["anees_rot"] > 5.0 * fej["anees_rot"]


@pytest.fixture(scope="module")
def short_ds():
    from sims.trajectory import SplineTrajectory

    traj = SplineTrajectory.builtin(duration_s=4.0)
    return build_vins_sim(traj, VinsSimConfig(duration_s=3.0, min_features=30), map_seed=5, noise_seed=6)


def test_vins_engine_cklam_with_one_clone_runs_exactly_as_drop(short_ds):
    cam = VinsCamera.from_dataset(short_ds)
    recs = [run_vins(short_ds, EngineVinsBackend(True, p, cam, WindowSchedule(4, 1))) for p in ("drop", "cklam")]
    np.testing.assert_array_equal(recs[0].T_est, recs[1].T_est)
    np.testing.assert_array_equal(recs[0].P, recs[1].P)
    assert recs[1].extras["backend_duplicates"] == 0


@pytest.mark.parametrize("policy", ["keep", "drop", "marg", "cklam"])
def test_vins_engine_every_policy_completes_a_run_that_comes_to_rest(policy):
    ds = build_vins_sim(resting_trajectory(), VinsSimConfig(min_features=30), map_seed=8, noise_seed=9)
    rec = run_vins(ds, EngineVinsBackend(True, policy, VinsCamera.from_dataset(ds), WindowSchedule(4, 3)))
    assert len(rec) == ds.num_frames and np.all(np.isfinite(rec.P)) and np.all(np.isfinite(rec.T_est))
    s = summarize_runs([rec])
    assert s["rmse_pos_m"] < 0.5 and s["rmse_rot_deg"] < 3.0


def test_optimize_repeats_on_qr_then_with_more_damping():
    """sims.cores.optimize: a refused linear system is tried again on QR, then with a larger lambda; the
    core's own settings are restored; when everything is refused the last error is raised."""
    from fejgraph.engine import LMSettings
    from fejgraph.errors import UnderconstrainedError
    from sims.cores import optimize

    class Core:
        def __init__(self, accept):
            self.lm, self.seen, self.accept = None, [], accept

        def optimize(self):
            self.seen.append(self.lm)
            if not self.accept(self.lm):
                raise UnderconstrainedError("refused", ())
            return "ok"

    lm = LMSettings(lambda_initial=1e-5, lambda_factor=10.0, lambda_upper_bound=1e-2)
    for accept, n in ((lambda s: True, 0), (lambda s: s.qr, 1), (lambda s: s.lambda_initial >= 1e-3, 3)):
        core = Core(accept)
        core.lm = lm
        assert optimize(core, lm) == ("ok", n) and core.lm is lm
        assert [s.qr for s in core.seen[:2]][: n + 1] == [False, True][: n + 1]
    core = Core(lambda s: False)
    core.lm = lm
    with pytest.raises(UnderconstrainedError):
        optimize(core, lm)
    assert [s.lambda_initial for s in core.seen] == pytest.approx([1e-5, 1e-5, 1e-4, 1e-3, 1e-2]) and core.lm is lm
