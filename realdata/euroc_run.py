"""EuRoC V1_01 (the gtsam wheel's ``eqvio_processed_30s.csv``) against a ground truth, every variant
through one registry, one ``summary.json``.

A variant is a function ``run(dataset, policy, options) -> VariantOutput`` registered under its
name with :func:`register_euroc_variant`. ``eqvio`` (GTSAM's equivariant filter,
:mod:`fejgraph.backends.eqvio`) is registered here; it has no marginalization policy and runs once
whatever ``policies`` asks. The smoother variants (``fej``, ``standard``, ``fixed``, ``batch``,
``lock-batch``, ``lock-incremental``) come from the VIO front end :mod:`realdata.euroc_vio` on the VINS
back ends of :mod:`fejgraph.backends`, registered when this module is imported.
Asking for a variant nobody registered raises :class:`VariantNotAvailable` naming it. A variant is registered like::

    from realdata.euroc_run import VariantOutput, register_euroc_variant

    def run_fej(dataset, policy, options) -> VariantOutput: ...
    register_euroc_variant("fej", run_fej)               # uses_policy=True: once per policy

Evaluation (:func:`run_euroc`): each estimate is associated with the ground truth by stamp
(``max_dt`` 0.01 s: the file's frames and the 20 Hz ground truth share stamps) and scored by ATE
after position-plus-yaw alignment (the VIO gauge; the primary ``ate_pos_m``) and after SE(3),
and RPE over 1 m and 5 m of path. A variant that reports covariances also gets ``nees``: the
latest pose's NEES against the ground truth in the first-pose gauge, 4-dof (position + yaw) and
6-dof, time-averaged (:mod:`.euroc_nees`), the figures ``nees_4dof.png`` / ``nees_6dof.png`` and
``nees/<key>.npz`` (stamps, covariances, NEES series).
Results are keyed ``"<variant>"`` (no policy) or ``"<variant>/<policy>"``.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from fejgraph.errors import FejgraphError
from fejgraph.io.trajectory import Trajectory, write_tum
from fejgraph import validation
from fejgraph.progress import run_label
from realdata.report import (evaluate_trajectory, figure_errors_over_time, figure_nees_over_time,
                                      figure_trajectories_vs_reference, format_results_table, positions_trajectory,
                                      write_json)
from fejgraph.trajectory_metrics import Alignment

__all__ = ["VariantOutput", "VariantNotAvailable", "register_euroc_variant", "euroc_variant_names",
           "available_euroc_variants", "VIO_VARIANT_NAMES", "PLANNED_VARIANTS", "POLICIES", "MIN_PAIRED_FRACTION",
           "GroundTruthError", "check_ground_truth", "parse_names", "run_euroc", "format_euroc_table"]

#: The smoother variants a VIO front end provides (registered by it, not here); the command knows their
#: names even when that front end did not load (then they are refused as not available, not unknown).
VIO_VARIANT_NAMES: tuple[str, ...] = ("fej", "standard", "fixed", "batch", "lock-batch", "lock-incremental")
#: Variants asked for that no front end provides yet: none any more (every one of the issue's has a back end).
PLANNED_VARIANTS: tuple[str, ...] = ()
POLICIES: tuple[str, ...] = ("keep", "drop", "marg", "cklam")
#: A result whose estimate is paired with the ground truth for a smaller share of its poses is warned about.
MIN_PAIRED_FRACTION = 0.9
RPE_DELTAS_M: tuple[float, ...] = (1.0, 5.0)


class VariantNotAvailable(FejgraphError):
    """A known variant whose estimator is not registered (or an unknown name)."""


@dataclass
class VariantOutput:
    """What a variant returns.

    ``trajectory``: the estimated IMU-body poses ``T_world_body`` at the stamps it reports (for a
    positions-only estimator, identity quaternions and ``has_orientation=False``); ``wall_s`` /
    ``cpu_s``: time of the estimator itself (no loading, no evaluation); ``gated_fraction``: the
    fraction of feature observations rejected by the estimator's gates, ``None`` if it does not
    say; ``extras``: anything else worth keeping in ``summary.json``; ``covariances``: the
    pose covariance of each estimate (then the result gets a real-data NEES, :mod:`.euroc_nees`).
    """

    trajectory: Trajectory
    wall_s: float
    cpu_s: float | None = None
    has_orientation: bool = True
    gated_fraction: float | None = None
    extras: dict = field(default_factory=dict)
    covariances: object = None     #: (n, 6, 6) pose covariances at the trajectory's stamps (GTSAM's chart), or None


@dataclass(frozen=True)
class _Entry:
    fn: Callable
    uses_policy: bool


_REGISTRY: dict[str, _Entry] = {}


def register_euroc_variant(name: str, fn: Callable, uses_policy: bool = True, replace: bool = False) -> None:
    """Register ``fn(dataset, policy, options) -> VariantOutput`` as variant ``name``.

    ``uses_policy``: run once per requested policy (``policy`` a name of :data:`POLICIES`); else
    once, with ``policy=None``. ``replace=False`` refuses to overwrite a registered name.
    """
    name = name.strip().lower()
    if name in _REGISTRY and not replace:
        raise ValueError(f"EuRoC variant {name!r} is already registered")
    _REGISTRY[name] = _Entry(fn, bool(uses_policy))


def available_euroc_variants() -> list[str]:
    return sorted(_REGISTRY)


def euroc_variant_names() -> list[str]:
    """Every name the command accepts: registered ones, the VIO front end's and any planned ones."""
    return sorted(set(_REGISTRY) | set(VIO_VARIANT_NAMES) | set(PLANNED_VARIANTS))


def parse_names(spec: str | Sequence[str], known: Sequence[str], what: str) -> list[str]:
    """:func:`fejgraph.validation.parse_names` raising :class:`VariantNotAvailable`."""
    return validation.parse_names(spec, known, what, VariantNotAvailable)


def _check_available(variants: Sequence[str]) -> None:
    missing = [v for v in variants if v not in _REGISTRY]
    if missing:
        raise VariantNotAvailable(
            f"variant(s) {', '.join(missing)} not available on EuRoC: not registered (the smoother variants "
            f"come from realdata.euroc_vio.register_euroc_vio_variants); "
            f"available now: {', '.join(available_euroc_variants())}")


# ---------------------------------------------------------------------------- the eqvio peer
def _run_eqvio_variant(dataset, policy, options) -> VariantOutput:
    from fejgraph.backends.eqvio import run_eqvio

    r = run_eqvio(dataset)
    return VariantOutput(positions_trajectory(r.t, r.positions), r.wall_s, r.cpu_s, has_orientation=False,
                         gated_fraction=None,
                         extras={"updates": r.n_updates, "frames": r.n_frames, "imu_samples": r.n_imu,
                                 "features": r.n_features,
                                 "final_landmarks": int(r.landmarks[-1]) if len(r.landmarks) else 0,
                                 "final_velocity": r.velocities[-1] if len(r.velocities) else None,
                                 "eqf_params": r.params,
                                 "note": "positions only (the binding exposes position() and velocity()); "
                                         "the filter's own outlier rejection is not counted by the binding"})


register_euroc_variant("eqvio", _run_eqvio_variant, uses_policy=False)


# ---------------------------------------------------------------------------- the run
def _key(variant: str, policy: str | None) -> str:
    return variant if policy is None else f"{variant}/{policy}"


class GroundTruthError(FejgraphError, ValueError):
    """The ground truth cannot score the data (its time range misses the data's)."""


def check_ground_truth(dataset, gt: Trajectory, label: str = "the ground truth") -> None:
    """Before running anything: raise :class:`GroundTruthError` if ``gt``'s time range does not
    overlap the data's (first to last frame). (Implausible motion is refused by the reader.)"""
    lo = float(dataset.t0)
    hi = float(dataset.frames[-1].t) if dataset.frames else lo
    g0, g1 = float(gt.stamps[0]), float(gt.stamps[-1])
    if g1 < lo or g0 > hi:
        raise GroundTruthError(f"{label} covers none of the data: ground truth t = {g0:.3f} .. {g1:.3f} s, data "
                               f"t = {lo:.3f} .. {hi:.3f} s (the same clock?)")


def _pairing_warning(key: str, res: Mapping, t0: float, label: str) -> str | None:
    """The warning for a result whose estimate is paired with the ground truth for less than
    :data:`MIN_PAIRED_FRACTION` of its poses, else None."""
    if res["paired_fraction"] >= MIN_PAIRED_FRACTION:
        return None
    (e0, e1), (g0, g1) = res["est_span_s"], res["ref_span_s"]
    return (f"{key}: only {100 * res['paired_fraction']:.0f} % of its {res['n_poses']} poses are paired with {label} "
            f"(estimate t = {e0 - t0:.2f} .. {e1 - t0:.2f} s, ground truth {g0 - t0:.2f} .. {g1 - t0:.2f} s after the "
            "data's start): its ATE and RPE cover those only")


def run_euroc(dataset, gt: Trajectory, variants: Sequence[str], policies: Sequence[str] = ("keep",),
              out_dir: str | Path | None = None, options: Mapping | None = None, figures: bool = True,
              log: Callable[[str], None] | None = None,
              on_result: Callable[[str, dict, dict], None] | None = None, gt_label: str = "the ground truth") -> dict:
    """Run the ``variants`` (each policy for those that use one) on ``dataset``, score them against ``gt``.

    Writes, when ``out_dir`` is given: ``summary.json``, ``trajectories/<key>.tum`` (``/`` in a
    key becomes ``_``), ``trajectories.png`` (top and side views after position-plus-yaw
    alignment, against the ground truth) and ``errors.png`` (position error over time).
    Returns the summary dict. Unavailable variants raise before anything runs. ``on_result(key,
    entry, series)``, if given, is called as soon as each run is scored (``series`` of
    :func:`~realdata.report.evaluate_trajectory`: ``t``, ``aligned``, ``ref``, ``pos_err_m``,
    ...), e.g. to stream it to the rerun viewer (``fejgraph euroc --rerun``). To run on the first
    seconds only, slice the data when reading it: ``read_eqvio_csv(max_duration=SECONDS)``.

    Every result reports ``paired_fraction`` (the share of its poses paired with ``gt``, which
    the metrics cover) and both time ranges; one under :data:`MIN_PAIRED_FRACTION` is warned
    about (``warnings.warn``, and ``summary["warnings"]``). A ground truth whose time range
    misses the data's raises :class:`GroundTruthError` before anything runs (``gt_label``
    names it in messages).
    """
    _check_available(variants)
    check_ground_truth(dataset, gt, gt_label)
    notes: list[str] = []
    policies = list(policies) or ["keep"]
    options = dict(options or {})
    duration = float(dataset.frames[-1].t - dataset.t0) if dataset.frames else 0.0
    results: dict[str, dict] = {}
    series: dict[str, dict] = {}
    outs: dict[str, VariantOutput] = {}
    nees_by_key: dict[str, dict] = {}
    for v in variants:
        entry = _REGISTRY[v]
        for pol in (policies if entry.uses_policy else [None]):
            key = _key(v, pol)
            if log:
                log(f"running {key} ...")
            t0 = time.perf_counter()
            with run_label(key):
                out = entry.fn(dataset, pol, options)
            total = time.perf_counter() - t0
            res, ser = evaluate_trajectory(out.trajectory, gt, Alignment.POS_YAW, [Alignment.SE3], RPE_DELTAS_M,
                                           has_orientation=out.has_orientation)
            if out.covariances is not None and out.has_orientation:
                from realdata.euroc_nees import nees_series, nees_summary

                ns = nees_series(out.trajectory.stamps, out.trajectory.poses(), out.covariances, gt.stamps,
                                 gt.poses())
                res["nees"] = nees_summary(ns)
                nees_by_key[key] = ns
            res.update({"variant": v, "policy": pol, "wall_s": out.wall_s, "cpu_s": out.cpu_s,
                        "wall_total_s": total, "duration_s": duration,
                        "realtime_factor": duration / out.wall_s if out.wall_s > 0 else None,
                        "gated_fraction": out.gated_fraction, "orientation": out.has_orientation,
                        "n_poses": len(out.trajectory), **out.extras})
            results[key], series[key], outs[key] = res, ser, out
            note = _pairing_warning(key, res, dataset.t0, gt_label)
            if note:
                warnings.warn(note, stacklevel=2)
                notes.append(note)
            if on_result is not None:
                on_result(key, res, ser)
            if log:
                log(f"  {key}: ATE {res['ate_pos_m']:.4f} m (pos+yaw), {res['ate']['se3']['pos_m']:.4f} m (SE3), "
                    f"{out.wall_s:.2f} s wall")
    summary = {
        "config": {"experiment": "euroc", "dataset": getattr(dataset, "path", None), "t0": dataset.t0,
                   "duration_s": duration, "variants": list(variants), "policies": policies,
                   "primary_alignment": Alignment.POS_YAW.value, "rpe_deltas_m": list(RPE_DELTAS_M),
                   "realtime_factor": "duration_s / wall_s (> 1: faster than real time)"},
        "results": results,
        "warnings": notes,
    }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for key, o in outs.items():
            (out / "trajectories").mkdir(exist_ok=True)
            write_tum(out / "trajectories" / f"{key.replace('/', '_')}.tum", o.trajectory)
            if key in nees_by_key:  # the covariances too, so that the NEES can be recomputed
                from fejgraph.io.results import write_npz

                (out / "nees").mkdir(exist_ok=True)
                ns = nees_by_key[key]
                write_npz(out / "nees" / f"{key.replace('/', '_')}.npz", t=o.trajectory.stamps,
                          P=np.asarray(o.covariances, float), t_scored=ns["t"], nees_4dof=ns["nees_4dof"],
                          nees_6dof=ns["nees_6dof"])
        if figures and series:
            ref = next(iter(series.values()))["ref"]
            # the densest reference among the runs for the background line
            for s in series.values():
                if len(s["ref"]) > len(ref):
                    ref = s["ref"]
            figure_trajectories_vs_reference(out / "trajectories.png", ref,
                                             {k: s["aligned"] for k, s in series.items()}, "ground truth",
                                             "EuRoC V1_01: estimates after position+yaw alignment")
            panels = {"position error [m]\n(pos+yaw aligned)": {k: (s["t"] - dataset.t0, s["pos_err_m"])
                                                                for k, s in series.items()}}
            if any(s["rot_err_deg"] is not None for s in series.values()):
                panels["orientation error [deg]"] = {k: (s["t"] - dataset.t0, s["rot_err_deg"])
                                                     for k, s in series.items() if s["rot_err_deg"] is not None}
            figure_errors_over_time(out / "errors.png", panels, "EuRoC V1_01: error over time")
            for name, dof in (("nees_4dof", 4), ("nees_6dof", 6)):
                if nees_by_key:
                    figure_nees_over_time(out / f"{name}.png", {k: s["t"] - dataset.t0 for k, s in nees_by_key.items()},
                                          {k: s[name] for k, s in nees_by_key.items()}, dof,
                                          f"EuRoC V1_01: latest-pose NEES, {dof} dof "
                                          f"({'position + yaw' if dof == 4 else 'pose'}), first-pose gauge",
                                          ylim_bottom=1e-2)
        summary["files"] = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()
                                  and p.name != "summary.json") + ["summary.json"]
        write_json(out / "summary.json", summary)
    return summary


EUROC_COLUMNS = (("ATE pos+yaw [m]", "ate_pos_m", ".4f"), ("ATE SE3 [m]", "ate.se3.pos_m", ".4f"),
                 ("ATE rot [deg]", "ate_rot_deg", ".3f"), ("RPE_pos 1m [m]", "rpe_pos.1m.trans_rmse_m", ".4f"),
                 ("wall [s]", "wall_s", ".2f"), ("cpu [s]", "cpu_s", ".2f"), ("RT factor", "realtime_factor", ".1f"),
                 ("gated", "gated_fraction", ".3f"), ("NEES 4dof", "nees.nees_4dof.mean", ".2f"),
                 ("NEES 6dof", "nees.nees_6dof.mean", ".2f"))


def format_euroc_table(summary: Mapping) -> str:
    return format_results_table(summary["results"], EUROC_COLUMNS)


# the smoother variants of the VIO front end (last: it registers them with this module)
from realdata.euroc_vio import register_euroc_vio_variants  # noqa: E402

register_euroc_vio_variants()
