"""The back ends' Levenberg-Marquardt settings and retried optimization (fejgraph.backends.lm)."""
import numpy as np
import pytest

from fejgraph.backends.vins import SmootherVinsBackend, VinsCamera, WindowSchedule
from sims.trajectory import SplineTrajectory
from sims.vins import VinsSimConfig, build_vins_sim
from sims.vins_run import run_vins


def test_optimize_repeats_on_qr_then_with_more_damping():
    """fejgraph.backends.lm.optimize: a refused linear system is tried again on QR, then with a larger lambda; the
    core's own settings are restored; when everything is refused the last error is raised."""
    from fejgraph.engine import LMSettings
    from fejgraph.errors import UnderconstrainedError
    from fejgraph.backends.lm import optimize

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


@pytest.mark.slow
def test_marg_fej_at_3px_does_not_diverge_with_the_study_damping():
    """Gore at 3 px, MARG with FEJ and one clone, run 1 of seed 0, 12 s: with the studies' Marquardt damping
    (fejgraph.backends.lm.study_lm_settings) the estimate stays near the truth; with GTSAM's ``lambda I`` it leaves it
    from frame 47 (ATE 1.6 m on this run, NEES in the hundreds), the failure the damping was chosen against."""
    from dataclasses import replace

    from fejgraph import data
    from fejgraph.backends.lm import study_lm_settings
    from sims.montecarlo import run_seeds

    traj = SplineTrajectory.from_tum(data.resolve("gore"))
    m, n = run_seeds(0, 1)
    ds = build_vins_sim(traj, VinsSimConfig(noise_px=3.0, duration_s=12.0), map_seed=m, noise_seed=n)
    cam = VinsCamera.from_dataset(ds)
    ate = {}
    for name, lm in (("study", study_lm_settings()), ("lambda I", replace(study_lm_settings(), diagonal_damping=False))):
        rec = run_vins(ds, SmootherVinsBackend("fej", "marg", cam, WindowSchedule(10, 1), lm))
        ate[name] = float(np.sqrt(np.mean(np.sum((rec.T_est[:, :3, 3] - rec.T_true[:, :3, 3]) ** 2, axis=1))))
    assert ate["study"] < 0.3 < 1.0 < ate["lambda I"], ate
