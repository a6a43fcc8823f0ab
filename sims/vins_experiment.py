"""The VINS marginalization study (Chen et al. 2023, Sec. 4, Table 1, Fig. 7) as one experiment.

Every Monte-Carlo run simulates the trajectory once per pixel-noise level (the same map and
noise seeds for all levels) and runs every estimator on the *same* measurements: the four
policies (KEEP, DROP, MARG, CKLAM) with FEJ on and off for each shifting-window size N, the
LOCK references (GTSAM's fixed-lag smoothers, matching window, one per N) and BATCH (iSAM2
over the whole history, once per noise level).

Results folder (see :mod:`sims.montecarlo` for ``sweep.json`` and ``runs/``)::

    DIR/sweep.json                          config and per-run seeds
    DIR/runs/<variant>/run_<k>.npz          t, T_true, T_est, P (6x6, latest clone), step_ms, seeds, extras
    DIR/runs/<variant>/run_<k>.failed.json  a run that stopped: frame, time and error
    DIR/summary.json                        {"config": {...}, "rows": [{"policy", "fej", "clones", "noise_px",
                                             "ate_rot_deg", "ate_pos_m", "anees_rot", "anees_pos",
                                             "ate_rot_deg_posyaw", "ate_pos_m_posyaw", "step_ms_mean", "step_ms_std",
                                             "runs_ok", "runs_failed", ...}]}
    DIR/table1.md, table1.csv, table1.tex   Table 1's layout
    DIR/fig7_px<noise>.png                  Fig. 7: grouped bars per policy, FEJ (plain) / No-FEJ (hatched)

Variant names: ``<policy>-<fej|nofej>-n<N>-px<noise>``, ``lock-batch-n<N>-px<noise>``,
``lock-incremental-n<N>-px<noise>``, ``batch-px<noise>``. Rows of LOCK and BATCH have
``policy`` ``"lock-batch"``, ``"lock-incremental"`` or ``"batch"``, ``fej`` false, and
BATCH ``clones`` 0 (it never marginalizes). ATE (``ate_rot_deg``, ``ate_pos_m``) is the RMSE over
all runs and steps with no alignment: the error the NEES measures, which keeps the initial error
in yaw and position that the prior allows and no measurement can remove (0.017 rad of yaw is
~1 deg). ``ate_rot_deg_posyaw``, ``ate_pos_m_posyaw``: the same after fitting each run's
estimated positions to the truth by a rotation about gravity and a translation
(:func:`fejgraph.trajectory_metrics.aligned_pose_errors`, the VIO gauge; OpenVINS's ``posyaw``),
i.e. the drift the estimator adds. ANEES as :func:`fejgraph.metrics.summarize_runs`. The report (summary,
Table 1, Fig. 7 from the saved runs) is :mod:`sims.vins_report`.
"""
from __future__ import annotations

import functools
import os
import platform
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

from fejgraph.backends.factory import make_vins_backend
from fejgraph.backends.lm import study_lm_settings
from fejgraph.backends.vins import VinsCamera, WindowSchedule
from fejgraph.blas_threads import limit_blas_threads
from fejgraph.errors import FejgraphError
from fejgraph.metrics import RunRecord
from fejgraph.policies import Policy
from fejgraph.progress import run_label
from fejgraph.variants import Variant
from sims.cores import CORE, check_saved_core
from sims.montecarlo import (RunFailure, call_variant, check_sweep_folder, check_sweep_settings, resumable_config,
                             run_sweep)

__all__ = ["VinsStudyConfig", "VariantSpec", "variant_specs", "vins_task", "run_vins_study", "check_vins_study",
           "limit_blas_threads", "ExperimentError", "REFERENCES"]

REFERENCES = ("lock-batch", "lock-incremental", "batch")
EXPERIMENT = "vins-marginalization"
#: The settings that choose variants: a resumed sweep may change them (each variant's runs depend
#: on the seeds and the other settings alone).
VARIANT_LISTS = ("policies", "fej", "clones", "noise_px", "references")
#: Largest pixel noise sigma (the camera is 752 x 480 px), and largest window or shifting window.
MAX_NOISE_PX, MAX_WINDOW = 100.0, 1000


class ExperimentError(FejgraphError, ValueError):
    """The study cannot start as asked (unknown policy or reference, bad setting)."""


@dataclass(frozen=True)
class VinsStudyConfig:
    """One study: which estimators on which simulations (the defaults reproduce Table 1's 1 px block)."""

    trajectory: str = "builtin"                       #: "builtin", a packaged data set ("gore") or a TUM file
    policies: tuple[str, ...] = ("keep", "drop", "marg", "cklam")
    fej: tuple[bool, ...] = (True, False)
    clones: tuple[int, ...] = (1, 3, 6)               #: shifting-window sizes N
    noise_px: tuple[float, ...] = (1.0,)
    duration_s: float | None = None                   #: None: the whole trajectory
    window: int = 10                                  #: clones kept after each marginalization
    references: tuple[str, ...] = REFERENCES          #: LOCK and BATCH back ends to run as well
    builtin_duration_s: float = 120.0                 #: length of the built-in trajectory
    #: Levenberg-Marquardt's initial damping of our smoothers (:func:`fejgraph.backends.lm.study_lm_settings`;
    #: None: its default 1e-5, GTSAM's).
    lm_lambda_initial: float | None = None
    #: DROP and CKLAM: a landmark whose track has ended is "marginalize"d with the leaving clone that
    #: sees it, or "remain"s while a clone observes it (fejgraph.backends.vins, "ended tracks"; sweeps made
    #: before the setting existed used "remain")
    ended_tracks: str = "marginalize"

    def __post_init__(self):
        pols = []
        for p in self.policies:
            try:
                pols.append(Policy.parse(p).value)
            except ValueError as exc:
                raise ExperimentError(str(exc)) from None
        bad = [r for r in self.references if r not in REFERENCES]
        if bad:
            raise ExperimentError(f"unknown reference {bad[0]!r}; choose from {', '.join(REFERENCES)}")
        for name, values in (("policies", pols), ("fej", [bool(f) for f in self.fej]), ("clones", list(self.clones)),
                             ("noise_px", [float(x) for x in self.noise_px]), ("references", list(self.references))):
            dup = next((v for i, v in enumerate(values) if v in values[:i]), None)
            if dup is not None:
                raise ExperimentError(f"{name} lists {dup!r} more than once ({', '.join(map(str, values))}): "
                                      "it would give duplicate rows")
        if not self.clones or not all(1 <= n <= MAX_WINDOW for n in self.clones) or not 1 <= self.window <= MAX_WINDOW:
            raise ExperimentError(f"clones and window must be in [1, {MAX_WINDOW}], got clones {self.clones}, "
                                  f"window {self.window}")
        from fejgraph.backends.vins import ENDED_TRACKS

        if self.ended_tracks not in ENDED_TRACKS:
            raise ExperimentError(f"ended_tracks must be one of {', '.join(ENDED_TRACKS)}, got {self.ended_tracks!r}")
        if not self.noise_px or not all(0 < x <= MAX_NOISE_PX for x in self.noise_px):  # NaN-safe
            raise ExperimentError(f"noise_px must be finite numbers in (0, {MAX_NOISE_PX:g}] px, got {self.noise_px}")
        if self.duration_s is not None and not 0 < self.duration_s < float("inf"):
            raise ExperimentError(f"duration must be a finite number of seconds > 0, got {self.duration_s}")
        if self.lm_lambda_initial is not None and not (0 < self.lm_lambda_initial < float("inf")):
            raise ExperimentError(f"lm_lambda_initial must be a finite number > 0, got {self.lm_lambda_initial}")
        if not 0 < self.builtin_duration_s <= 3600:
            raise ExperimentError(f"builtin_duration_s must be in (0, 3600] s, got {self.builtin_duration_s}")


@dataclass(frozen=True)
class VariantSpec:
    name: str
    kind: str            #: "smoother", "lock-batch", "lock-incremental" or "batch"
    policy: str          #: policy value, or the reference's kind
    fej: bool
    clones: int
    noise_px: float


def variant_specs(cfg: VinsStudyConfig) -> list[VariantSpec]:
    out = []
    for px in cfg.noise_px:
        for n in cfg.clones:
            for fej in cfg.fej:
                for p in cfg.policies:
                    pol = Policy.parse(p).value
                    out.append(VariantSpec(f"{pol}-{'fej' if fej else 'nofej'}-n{n}-px{px:g}", "smoother", pol,
                                           bool(fej), int(n), float(px)))
            for r in cfg.references:
                if r != "batch":
                    out.append(VariantSpec(f"{r}-n{n}-px{px:g}", r, r, False, int(n), float(px)))
        if "batch" in cfg.references:
            out.append(VariantSpec(f"batch-px{px:g}", "batch", "batch", False, 0, float(px)))
    return out


@functools.lru_cache(maxsize=4)
def _trajectory(spec: str, builtin_duration_s: float):
    from fejgraph.data import resolve
    from sims.trajectory import SplineTrajectory

    if spec == "builtin":
        return SplineTrajectory.builtin(duration_s=builtin_duration_s)
    return SplineTrajectory.from_tum(resolve(spec))


def check_vins_study(cfg: VinsStudyConfig) -> float:
    """Read the study's trajectory (once per process: :func:`fejgraph.io.read_tum` through
    :meth:`sims.trajectory.SplineTrajectory.from_tum`, with its plausibility checks) and check that
    ``cfg.duration_s`` fits in it; returns the seconds a run can last. Raises
    :class:`fejgraph.errors.DataFormatError` naming the file and line of a bad trajectory, or
    :class:`ExperimentError`: call it before any run, so a bad file is one error, not N failed runs."""
    from sims.vins import VinsSimConfig

    traj = _trajectory(cfg.trajectory, cfg.builtin_duration_s)
    sim = VinsSimConfig()
    room = traj.end - (traj.start + sim.start_s) - 1.0 / sim.imu_rate_hz
    if cfg.duration_s is not None and cfg.duration_s > room + 1e-9:
        raise ExperimentError(f"duration {cfg.duration_s:g} s is longer than the trajectory {cfg.trajectory!r} "
                              f"allows ({room:.2f} s)")
    return float(room)


def make_backend(spec: VariantSpec, ds, window: int, lm_lambda_initial: float | None = None,
                 ended_tracks: str = "remain"):
    """The back end of one study variant for dataset ``ds`` (:func:`make_vins_backend`;
    ``lm_lambda_initial``: our smoothers' LM initial damping, None for the default; GTSAM's LOCK and
    BATCH keep their own)."""
    variant = (Variant.FEJ if spec.fej else Variant.STANDARD) if spec.kind == "smoother" else spec.kind
    return make_vins_backend(variant, spec.policy, VinsCamera.from_dataset(ds),
                             WindowSchedule(window, max(spec.clones, 1)), study_lm_settings(lm_lambda_initial),
                             ended_tracks)


def vins_task(run_index: int, map_seed: int, noise_seed: int, *, study: dict,
              only: Sequence[str] | None = None) -> dict[str, RunRecord | RunFailure]:
    """One Monte-Carlo run: per noise level one dataset, every variant on it (a failing one is a
    RunFailure); ``only``: just these variants (a per-variant unit of :func:`sims.montecarlo.run_sweep`;
    the dataset depends on the seeds and the noise level only, so the result is the same)."""
    from sims.vins import VinsSimConfig, build_vins_sim
    from sims.vins_run import run_vins

    limit_blas_threads(1)
    cfg = _config_from_dict(study)
    traj = _trajectory(cfg.trajectory, cfg.builtin_duration_s)
    specs = [s for s in variant_specs(cfg) if only is None or s.name in only]
    out: dict[str, RunRecord | RunFailure] = {}
    for px in sorted({s.noise_px for s in specs}, key=list(cfg.noise_px).index):
        sim = VinsSimConfig(noise_px=float(px), duration_s=cfg.duration_s)
        ds = call_variant(build_vins_sim, traj, sim, map_seed, noise_seed)
        for s in (s for s in specs if s.noise_px == px):
            with run_label(f"run {run_index} {s.name}"):
                out[s.name] = ds if isinstance(ds, RunFailure) else call_variant(
                    lambda: run_vins(ds, make_backend(s, ds, cfg.window, cfg.lm_lambda_initial,
                                                      cfg.ended_tracks)))
    return out


def _config_from_dict(d: dict) -> VinsStudyConfig:
    keys = {f for f in VinsStudyConfig.__dataclass_fields__}
    d = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in keys}
    d.setdefault("ended_tracks", "remain")  # sweep_params leaves out "remain", the rule before the setting
    return VinsStudyConfig(**d)


def _machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": platform.python_version()}


def study_config(cfg: VinsStudyConfig) -> dict:
    from sims.vins import VinsSimConfig
    from sims.vins_run import VinsFrontEndParams

    return {"experiment": EXPERIMENT, **asdict(cfg), "core": CORE, "variants": [s.name for s in variant_specs(cfg)],
            "sim": asdict(VinsSimConfig(duration_s=cfg.duration_s)), "front_end": asdict(VinsFrontEndParams()),
            "machine": _machine()}


def saved_study_settings(out_dir: str | Path) -> dict:
    """The :class:`VinsStudyConfig` fields, ``runs`` and ``seed`` of the VINS sweep saved in
    ``out_dir/sweep.json`` (for resuming with the same ones). Raises
    :class:`sims.montecarlo.ResumeError` if ``out_dir`` holds no VINS sweep, and :class:`ExperimentError`
    if it ran on a core this version does not have (:func:`sims.cores.check_saved_core`)."""
    cfg = resumable_config(out_dir, EXPERIMENT)
    mc = cfg["montecarlo"]
    try:
        check_saved_core(cfg.get("core"))
    except ValueError as exc:
        raise ExperimentError(f"{out_dir}: {exc}") from None
    out = {k: cfg[k] for k in VinsStudyConfig.__dataclass_fields__ if k in cfg}
    out.update(runs=mc.get("n_runs"), seed=mc.get("seed"))
    out.setdefault("ended_tracks", "remain")
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in out.items() if k in ("duration_s", "lm_lambda_initial") or v is not None}


def sweep_params(cfg: VinsStudyConfig) -> dict:
    """What ``--resume`` compares: the study's fields and the core (:data:`sims.cores.CORE`), without
    ``lm_lambda_initial`` when it is the default and without ``ended_tracks`` when it is "remain", the
    rule of the sweeps made before the setting existed (so those resume without a warning, and one of
    them resumed under another rule is refused)."""
    d = {**asdict(cfg), "core": CORE}
    if d["lm_lambda_initial"] is None:
        del d["lm_lambda_initial"]
    if d["ended_tracks"] == "remain":
        del d["ended_tracks"]
    return d


def run_vins_study(cfg: VinsStudyConfig, runs: int, seed: int, out_dir: str | Path, *, workers: int | None = 1,
                   resume: bool = False, retry_failed: bool = False, overwrite: bool = False,
                   progress: bool | None = None,
                   per_variant: bool = True) -> dict:
    """Run the sweep (:func:`sims.montecarlo.run_sweep`) and write the report; returns ``summary.json``'s content.

    ``per_variant``: one work unit per (run, variant), so that an interrupted sweep keeps every
    variant that finished and ``resume`` runs only the missing ones (a Gore run of 24 variants
    is about 20 min of CPU)."""
    limit_blas_threads(1)
    check_sweep_settings(runs, seed, workers)
    check_vins_study(cfg)
    check_sweep_folder(out_dir, EXPERIMENT, resume, overwrite)
    specs = variant_specs(cfg)
    conf = study_config(cfg)
    run_sweep(vins_task, out_dir, variants=[s.name for s in specs], n_runs=runs, seed=seed,
              params={"study": sweep_params(cfg)}, config=conf, workers=workers, resume=resume,
              retry_failed=retry_failed, overwrite=overwrite, progress=progress, per_variant=per_variant,
              resume_may_change=tuple(f"study.{k}" for k in VARIANT_LISTS))
    from sims.vins_report import write_vins_report

    return write_vins_report(out_dir, cfg, conf)
