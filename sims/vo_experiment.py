"""The VO room consistency study (Dong-Si & Mourikis 2012, Fig. 2/3) as one experiment.

Pieces, each usable on its own:

- :func:`fejgraph.backends.make_vo_backend`: estimator variant -> VO back end (our smoother or GTSAM's);
- :class:`VoStudyConfig`: which estimators on which simulation (checked when made);
- :func:`vo_task`: one Monte-Carlo run, every variant on the *same* simulated
  measurements (the picklable task of :func:`sims.montecarlo.run_sweep`);
- :func:`run_vo_study`: the sweep of a :class:`VoStudyConfig` plus the report;
- :func:`sims.vo_report.write_vo_report`: summary, tables and figures from the saved runs only
  (what ``fejgraph report DIR`` calls; nothing is rerun).

Results folder (see :mod:`sims.montecarlo` for ``sweep.json`` and ``runs/``)::

    DIR/sweep.json                 config (VO room, front end, variants, machine) and seeds
    DIR/runs/<variant>/run_<k>.npz t, T_true, T_est, P, step_ms, seeds
    DIR/summary.json               {"config", "variants": {NAME: {anees, ...}}, "details"}
    DIR/summary.md, summary.csv    the table of :func:`sims.vo_report.format_table`
    DIR/consistency.png            NEES (chi-square band), RMS attitude, RMS position over time
    DIR/nees_components.png        orientation and world-position NEES (3 dof each)
    DIR/trajectories.png           run 0: truth and every variant, top and side views
"""
from __future__ import annotations

import os
import platform
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from fejgraph.backends.factory import BATCH_BACKENDS, check_vo_backends, make_vo_backend
from fejgraph.blas_threads import limit_blas_threads
from sims.cores import CORE, check_saved_core
from fejgraph.errors import FejgraphError
from fejgraph.metrics import RunRecord
from fejgraph.progress import run_label
from fejgraph.variants import Variant
from sims.montecarlo import (RunFailure, SweepError, call_variant, check_sweep_folder, check_sweep_settings,
                             resumable_config, run_sweep)
from sims.vo_report import write_vo_report

__all__ = [
    "VoStudyConfig",
    "DEFAULT_VARIANTS",
    "ExperimentError",
    "parse_variants",
    "vo_task",
    "run_vo_study",
    "check_out_dir",
    "check_run_settings",
    "saved_study_settings",
]

#: The README's first command: a short stereo comparison (4 runs of 30 s, about 1.5 min on 2 idle cores).
DEFAULT_VARIANTS = ("fej", "standard", "batch")
EXPERIMENT = "vo-room"


class ExperimentError(FejgraphError, ValueError):
    """An experiment cannot start as asked (unknown variant, missing back end, folder in use)."""


# ---------------------------------------------------------------------------- variants

def parse_variants(names: str | Iterable[str]) -> list[Variant]:
    """``"fej,standard"`` or ``["fej", "standard"]`` -> Variants, in order, without repeats.

    Raises :class:`ExperimentError` naming an unknown variant and the valid names.
    """
    if isinstance(names, str):
        names = names.split(",")
    out: list[Variant] = []
    for n in names:
        if not str(n).strip():
            continue
        try:
            v = n if isinstance(n, Variant) else Variant.parse(str(n))
        except ValueError as exc:
            raise ExperimentError(str(exc)) from None
        if v not in out:
            out.append(v)
    if not out:
        raise ExperimentError(f"no variant given; choose from {', '.join(v.value for v in Variant)}")
    return out


@dataclass(frozen=True)
class VoStudyConfig:
    """One VO room study: which estimators on which simulation (the defaults: the README's short stereo
    comparison). Checked when made: :class:`ExperimentError` names the first setting out of range."""

    camera: str = "stereo"                       #: "stereo" (5 Hz, baseline 0.12 m) or "mono" (10 Hz, scale prior)
    duration_s: float = 30.0                     #: simulated time per run, the same for every variant
    #: names of :class:`fejgraph.variants.Variant` (a string ``"fej,standard"`` is split), in order, without repeats
    variants: tuple[str, ...] = DEFAULT_VARIANTS
    window: int = 40                             #: sliding-window size in poses (the paper's 40)
    #: what BATCH runs on (:data:`fejgraph.backends.factory.BATCH_BACKENDS`, :func:`fejgraph.backends.make_vo_backend`)
    batch_backend: str = "lm"
    #: other :class:`sims.vo_room.VoRoomConfig` fields than the paper's defaults, e.g.
    #: ``{"camera_direction": "inward", "wall_offset_m": 3.0}`` (recorded in the config)
    room: dict = field(default_factory=dict)
    #: what FIXED means (:data:`fejgraph.backends.vo_fixed.FIXED_DEFINITIONS`)
    fixed_definition: str = "blanket"
    #: when a landmark leaves the window under FEJ and STANDARD (:mod:`fejgraph.backends.vo_landmark_exit`)
    landmark_exit: str = "last-observer"

    def __post_init__(self):
        from fejgraph.backends.vo_fixed import FIXED_DEFINITIONS
        from fejgraph.backends.vo_landmark_exit import LANDMARK_EXITS
        from sims.vo_room import VoRoomConfig

        object.__setattr__(self, "variants", tuple(v.value for v in parse_variants(self.variants)))
        object.__setattr__(self, "room", dict(self.room or {}))
        if self.camera not in ("mono", "stereo"):
            raise ExperimentError(f"camera must be 'mono' or 'stereo', got {self.camera!r}")
        if self.window < 2:
            raise ExperimentError(f"window must be >= 2 poses, got {self.window}")
        try:
            VoRoomConfig(camera=self.camera, duration_s=self.duration_s, window=self.window, **self.room)
        except (TypeError, ValueError) as exc:
            raise ExperimentError(f"invalid VO room setting: {exc}") from None
        if self.batch_backend not in BATCH_BACKENDS:
            raise ExperimentError(f"batch_backend must be one of {BATCH_BACKENDS}, got {self.batch_backend!r}")
        try:
            FIXED_DEFINITIONS.check(self.fixed_definition)
            LANDMARK_EXITS.check(self.landmark_exit)
        except ValueError as exc:
            raise ExperimentError(str(exc)) from None

    def sweep_params(self) -> dict:
        """What ``--resume`` compares (and :func:`vo_task` receives): the fields and the core
        (:data:`sims.cores.CORE`); ``room``, ``fixed_definition`` and ``landmark_exit`` only when not the
        default, so that sweeps started before they existed resume with the same parameters."""
        params = {"camera": self.camera, "duration_s": float(self.duration_s), "variants": list(self.variants),
                  "window": int(self.window), "batch_backend": self.batch_backend}
        if self.room:
            params["room"] = self.room
        params["core"] = CORE
        if self.fixed_definition != "blanket":
            params["fixed_definition"] = self.fixed_definition
        if self.landmark_exit != "last-observer":
            params["landmark_exit"] = self.landmark_exit
        return params


# ---------------------------------------------------------------------------- one run

def vo_task(run_index: int, map_seed: int, noise_seed: int, *, camera: str, duration_s: float,
            variants: Sequence[str], window: int = 40, batch_backend: str = "lm",
            room: Mapping | None = None, only: Sequence[str] | None = None,
            core: str = CORE, fixed_definition: str = "blanket",
            landmark_exit: str = "last-observer") -> dict[str, RunRecord | RunFailure]:
    """One Monte-Carlo run of the VO room: the dataset is built once from ``(map_seed, noise_seed)``
    and every variant runs on the same measurements (and the same frame-1 guess). ``room``: further
    :class:`sims.vo_room.VoRoomConfig` fields (e.g. ``camera_direction``, ``wall_offset_m``);
    ``only``: run just these of ``variants`` (a per-variant work unit of :func:`sims.montecarlo.run_sweep`);
    ``core``: the sweep's recorded core (:func:`sims.cores.check_saved_core`).

    Returns ``{variant.value: RunRecord | RunFailure}``; a variant that raises becomes a
    :class:`sims.montecarlo.RunFailure` and the others still run.
    """
    from sims.vo_room import VoRoomConfig, build_vo_room
    from sims.vo_run import run_vo

    check_saved_core(core)
    limit_blas_threads(1)  # in every worker: OpenBLAS's threads cost 10x on a shared machine
    ds = build_vo_room(VoRoomConfig(camera=camera, duration_s=duration_s, window=window, **(room or {})),
                       map_seed, noise_seed)
    mono = camera == "mono"

    def one(v: Variant) -> RunRecord:
        with run_label(f"run {run_index} {v.value}"):
            return run_vo(ds, make_vo_backend(v, ds.camera_model, mono, window, batch_backend,
                                              fixed_definition, landmark_exit))

    return {v.value: call_variant(one, v) for v in parse_variants(variants) if only is None or v.value in only}


# ---------------------------------------------------------------------------- the study

def _machine() -> dict:
    """Where the step times were measured (DESIGN.md: times are reported with the machine)."""
    from importlib.metadata import PackageNotFoundError, version

    def ver(dist: str) -> str:
        try:
            return version(dist)
        except PackageNotFoundError:
            return "unknown"

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "gtsam": ver("gtsam"), "numpy": ver("numpy")}


def study_config(cfg: VoStudyConfig) -> dict:
    """What ``sweep.json`` / ``summary.json`` record as ``config`` (besides the Monte-Carlo seeds)."""
    from sims.vo_room import VoRoomConfig
    from sims.vo_run import FrontEndParams

    return {"experiment": EXPERIMENT, "camera": cfg.camera, "duration_s": float(cfg.duration_s),
            "window": int(cfg.window), "variants": list(cfg.variants), "batch_backend": cfg.batch_backend,
            "vo_room": asdict(VoRoomConfig(camera=cfg.camera, duration_s=cfg.duration_s, window=cfg.window,
                                           **cfg.room)),
            "front_end": asdict(FrontEndParams()), "machine": _machine(), "core": CORE,
            "fixed_definition": cfg.fixed_definition, "landmark_exit": cfg.landmark_exit}


def check_out_dir(out_dir: str | Path, resume: bool = False, overwrite: bool = False) -> None:
    """Check ``out_dir`` before anything runs: with ``resume`` it must hold a VO room sweep
    (:func:`sims.montecarlo.resumable_config`), else it must not hold a sweep unless ``overwrite``
    (:func:`sims.montecarlo.check_fresh_folder`); and it must be writable. Raises a
    :class:`fejgraph.errors.FejgraphError` naming the cause."""
    check_sweep_folder(out_dir, EXPERIMENT, resume, overwrite)


def run_vo_study(cfg: VoStudyConfig, runs: int = 4, seed: int = 0, out_dir: str | Path = "results/vo", *,
                 workers: int | None = None, scheduler: str | None = None, resume: bool = False,
                 overwrite: bool = False, progress: bool | None = None, per_variant: bool = True) -> dict:
    """Run the VO room Monte-Carlo study ``cfg`` and write its results folder (module docstring).

    Args:
        cfg: the study (:class:`VoStudyConfig`).
        runs: Monte-Carlo runs.
        seed: base seed (:func:`sims.montecarlo.run_seeds`).
        workers: local processes (default ``os.cpu_count()``; 1 runs inline).
        scheduler: ``tcp://HOST:PORT`` of a Dask scheduler (extra ``dist``) instead of local processes.
        resume: skip runs already in ``out_dir``; ``overwrite``: delete ``out_dir/runs`` first.
        progress: progress bar on stderr (default: only if stderr is a terminal).
        per_variant: one work unit per (run, variant) (:func:`sims.montecarlo.run_sweep`): an
            interrupted sweep keeps the variants that finished; each rebuilds the run's dataset
            from its seeds (identical measurements, about 0.1 s).

    Returns the summary written to ``out_dir/summary.json``. Raises :class:`ExperimentError` for a
    setting out of range or a folder that holds another sweep, and
    :class:`fejgraph.backends.BackendError` for a missing back end.
    """
    check_run_settings(runs, seed, workers, scheduler)
    check_out_dir(out_dir, resume, overwrite)
    check_vo_backends(cfg.variants, cfg.batch_backend)  # fail now, not once per run
    try:
        run_sweep(vo_task, out_dir, variants=list(cfg.variants), n_runs=int(runs), seed=int(seed),
                  params=cfg.sweep_params(), config=study_config(cfg), workers=workers,
                  scheduler_address=scheduler, resume=resume, overwrite=overwrite, progress=progress,
                  per_variant=per_variant)
    except ValueError as exc:
        if isinstance(exc, FejgraphError):
            raise
        raise ExperimentError(str(exc)) from None
    return write_vo_report(out_dir)


def check_run_settings(runs: int, seed: int, workers: int | None = None, scheduler: str | None = None) -> None:
    """Raise :class:`ExperimentError` naming the first of runs, seed, workers and scheduler out of range
    (:func:`sims.montecarlo.check_sweep_settings`)."""
    try:
        check_sweep_settings(runs, seed, workers, scheduler)
    except SweepError as exc:
        raise ExperimentError(str(exc)) from None


def saved_study_settings(out_dir: str | Path) -> dict:
    """Settings of the VO room sweep saved in ``out_dir/sweep.json`` (for resuming with the same
    ones): ``runs``, ``seed`` and the :class:`VoStudyConfig` fields ``camera, duration_s, variants,
    window, batch_backend``, ``room`` (the room settings other than the defaults, if any),
    ``fixed_definition`` and ``landmark_exit``. Raises
    :class:`sims.montecarlo.ResumeError` if ``out_dir`` holds no VO room sweep, and :class:`ExperimentError`
    if it ran on a core this version does not have (:func:`sims.cores.check_saved_core`)."""
    cfg = resumable_config(out_dir, EXPERIMENT)
    mc = cfg.get("montecarlo", {})
    try:
        check_saved_core((mc.get("params") or {}).get("core"))
    except ValueError as exc:
        raise ExperimentError(f"{out_dir}: {exc}") from None
    out = {"camera": cfg.get("camera"), "runs": mc.get("n_runs"), "seed": mc.get("seed"),
           "duration_s": cfg.get("duration_s"), "variants": cfg.get("variants"), "window": cfg.get("window"),
           "batch_backend": cfg.get("batch_backend"), "room": (mc.get("params") or {}).get("room"),
           "fixed_definition": (mc.get("params") or {}).get("fixed_definition", "blanket"),
           "landmark_exit": (mc.get("params") or {}).get("landmark_exit", "last-observer")}
    return {k: v for k, v in out.items() if v is not None}
