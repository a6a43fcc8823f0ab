"""Logging while a study runs: a back end wrapped so that every step is logged after it, and a
finished run scored against a reference without covariances (EuRoC)."""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from fejgraph.viz.viewer.logger import RerunLogger

__all__ = ["LiveLoggingBackend", "log_live", "log_aligned_run"]


class LiveLoggingBackend:
    """A VO back end that logs each step to a :class:`RerunLogger` after running it (see :func:`log_live`)."""

    def __init__(self, backend, logger: RerunLogger, variant: str, T_true: np.ndarray, times: np.ndarray):
        self.backend, self.logger, self.variant = backend, logger, variant
        self.T_true, self.times = np.asarray(T_true, dtype=float), np.asarray(times, dtype=float)
        self._monitored = 0       # observability-monitor records already logged

    def step(self, k, pose_key, pose_guess, new_landmarks, measurements) -> float:
        ms = self.backend.step(k, pose_key, pose_guess, new_landmarks, measurements)
        pose_key = getattr(pose_key, "pose", pose_key)  # VINS back ends take the clone's ImuKeys
        b, t = self.backend, float(self.times[k])
        T_est = b.pose(pose_key).matrix()
        self.logger.log_step(self.variant, k, t, self.T_true[k], T_est, b.covariance(pose_key), ms)
        sm = getattr(b, "smoother", None)
        if sm is not None and hasattr(sm, "key_slots"):  # our smoother
            self.logger.log_smoother_state(self.variant, k, t, sm)
        mon = getattr(sm, "monitor", None)
        if mon is not None and len(mon.injected) > self._monitored:   # a marginalization this step
            self._monitored = len(mon.injected)
            self.logger.log_scalar(self.variant, k, t, "spurious_information", mon.injected[-1])
        return ms

    def pose(self, key):
        return self.backend.pose(key)

    def point(self, key):
        return self.backend.point(key)

    def covariance(self, key):
        return self.backend.covariance(key)

    def __getattr__(self, name: str) -> Any:  # anything else the driver asks of the back end
        return getattr(self.backend, name)


def log_live(dataset, backend, logger: RerunLogger, variant: str | None = None, *, T_true=None, times=None,
             points_world=None) -> LiveLoggingBackend:
    """Wrap ``backend`` so that a driver such as :func:`sims.vo_run.run_vo` (or :func:`sims.vins_run.run_vins`)
    logs every step live.

    Args:
        dataset (object): the simulated run (``T_world_cam`` (n, 4, 4) and ``times`` (n,); ``points_world``
            (m, 3), if present, is logged as the true map).
        backend (object): the VO / VINS back end; with a ``smoother`` attribute its state is logged after
            each step.
        logger: where to log.
        variant: entity name (default ``backend.variant.value`` or ``"estimate"``).
        T_true (numpy.ndarray | None): the truth (n, 4, 4) of what ``backend.pose`` estimates, instead of
            ``dataset.T_world_cam`` (e.g. a VINS dataset's body poses).
        times (numpy.ndarray | None): the time line's seconds (n,), instead of ``dataset.times`` (VINS:
            ``t_cam - t_cam[0]``).
        points_world (numpy.ndarray | None): the true map, instead of ``dataset.points_world`` (VINS:
            ``features_world``).

    Example::

        log = RerunLogger(open_recording(save="run.rrd"))
        record = run_vo(ds, log_live(ds, SmootherVoBackend(Variant.FEJ, ds.camera_model, False), log))
        log.close()
    """
    if variant is None:
        v = getattr(backend, "variant", None)
        variant = getattr(v, "value", None) or (str(v) if v is not None else "estimate")
    points_world = getattr(dataset, "points_world", None) if points_world is None else points_world
    if points_world is not None:
        logger.log_truth_map(points_world)
    return LiveLoggingBackend(backend, logger, variant, dataset.T_world_cam if T_true is None else T_true,
                              dataset.times if times is None else times)


def log_aligned_run(logger: RerunLogger, variant: str, series: Mapping, ref_stamps: np.ndarray,
                    t0: float = 0.0, max_dt: float = 0.01) -> int:
    """Log a finished run scored against a reference, one step per associated pose; returns the steps logged.

    ``series``: :func:`realdata.report.evaluate_trajectory`'s (``t`` reference stamps of
    the pairs, ``aligned`` (m, 3) estimated positions after the alignment, ``ref`` (m, 3),
    ``pos_err_m``, ``rot_err_deg`` or ``None``). Time lines: ``step`` = index of the pair's stamp
    in ``ref_stamps`` counted from the first stamp at or after ``t0 - max_dt`` (so runs of several
    variants share steps), ``t`` = stamp ``- t0``. Entities: ``world/truth/trajectory`` and
    ``world/truth/position`` (once per step), ``world/estimate/<v>/trajectory`` and ``/position``,
    ``metrics/<v>/pos_err_m`` (and ``rot_err_deg`` with orientation).
    """
    rr = logger.rr
    stamps = np.asarray(ref_stamps, dtype=float)
    t = np.asarray(series["t"], dtype=float)
    steps = np.searchsorted(stamps, t - 1e-9) - int(np.searchsorted(stamps, t0 - max_dt))
    aligned, ref = np.asarray(series["aligned"], float), np.asarray(series["ref"], float)
    errs = {"pos_err_m": series["pos_err_m"]}
    if series.get("rot_err_deg") is not None:
        errs["rot_err_deg"] = series["rot_err_deg"]
    tr = logger._track(variant, tuple(errs))
    base = f"world/estimate/{variant}"
    for i, k in enumerate(steps.tolist()):
        logger.log_truth_position(k, t[i] - t0, ref[i])
        logger.set_time(k, t[i] - t0)
        tr.steps += 1
        tr.positions.append(aligned[i])
        logger.rec.log(f"{base}/trajectory", rr.LineStrips3D([np.array(tr.positions)], colors=[tr.color], radii=0.01))
        logger.rec.log(f"{base}/position", rr.Points3D([aligned[i]], colors=[tr.color], radii=0.03))
        for name, v in errs.items():
            logger.rec.log(f"metrics/{variant}/{name}", rr.Scalars(float(v[i])))
    logger.rec.flush()
    return len(steps)
