"""Toy Monte-Carlo tasks for the sweep runner's tests (importable by worker processes by name)."""
from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np

from fejgraph.metrics import RunRecord
from sims.montecarlo import call_variant

VARIANTS = ["consistent", "overconfident", "flaky"]
K_OVER = 4.0


def _flaky(run_index: int, rec: RunRecord) -> RunRecord:
    if run_index == 1:
        raise ValueError(f"flaky variant diverged in run {run_index}")
    return rec


def toy_task(run_index: int, map_seed: int, noise_seed: int, n_steps: int = 25, task_fail_run: int = -1,
             interrupt_run: int = -1, interrupt_flag: str = "", interrupt_variant: str = "", only=None) -> dict:
    """A toy estimator: T_est = T_true Exp(-xi), xi ~ N(0, P), so NEES ~ chi2(6).

    Variants: "consistent" reports P; "overconfident" reports P / 4 (NEES 4x larger);
    "flaky" is "consistent" but raises in run 1. The whole task raises in ``task_fail_run``
    and raises KeyboardInterrupt in ``interrupt_run`` while the file ``interrupt_flag`` exists
    (only when asked for ``interrupt_variant``, if given). ``only``: return just these variants.
    """
    hit = not interrupt_variant or (only is not None and interrupt_variant in only)
    if run_index == interrupt_run and interrupt_flag and Path(interrupt_flag).exists() and hit:
        raise KeyboardInterrupt
    if run_index == task_fail_run:
        raise RuntimeError(f"simulator blew up in run {run_index}")
    rng_map, rng = np.random.default_rng(map_seed), np.random.default_rng(noise_seed)
    radius, height = rng_map.uniform(2, 5), rng_map.uniform(0, 2)
    t = 0.1 * np.arange(n_steps)
    sig = np.r_[np.full(3, 0.01), np.full(3, 0.05)]
    T_true, T_est, P = np.zeros((n_steps, 4, 4)), np.zeros((n_steps, 4, 4)), np.zeros((n_steps, 6, 6))
    for k in range(n_steps):
        Tt = gtsam.Pose3(gtsam.Rot3.Rz(t[k]), gtsam.Point3(radius * np.cos(t[k]), radius * np.sin(t[k]), height))
        A = np.eye(6) + 0.2 * rng.normal(size=(6, 6))
        Pk = (A @ A.T) * np.outer(sig, sig)
        xi = rng.multivariate_normal(np.zeros(6), Pk)
        T_true[k], T_est[k], P[k] = Tt.matrix(), Tt.compose(gtsam.Pose3.Expmap(-xi)).matrix(), Pk
    step_ms = rng.uniform(1.0, 3.0, n_steps)       # deterministic "timings" so summaries compare exactly
    rec = RunRecord(t, T_true, T_est, P, step_ms, extras={"rejected": np.array(run_index)})
    out = {"consistent": rec,
           "overconfident": RunRecord(t, T_true, T_est, P / K_OVER, step_ms),
           "flaky": call_variant(_flaky, run_index, rec)}
    return out if only is None else {v: out[v] for v in only}



def toy_task_of(run_index, map_seed, noise_seed, variants=(), **kw):
    """``toy_task`` restricted to ``variants`` (a task whose params name its variants, like the VO study's)."""
    return {v: r for v, r in toy_task(run_index, map_seed, noise_seed, **kw).items() if v in variants}
