"""A short simulated VINS run for the back ends' and the driver's tests (built once per process)."""
from functools import lru_cache

from fejgraph.blas_threads import limit_blas_threads


@lru_cache(maxsize=None)
def short_vins_run():
    """3 s of the built-in trajectory (map seed 5, noise seed 6, at least 30 features a frame)."""
    from sims.trajectory import SplineTrajectory
    from sims.vins import VinsSimConfig, build_vins_sim

    limit_blas_threads(1)
    traj = SplineTrajectory.builtin(duration_s=4.0)
    return build_vins_sim(traj, VinsSimConfig(duration_s=3.0, min_features=30), map_seed=5, noise_seed=6)
