"""Monte-Carlo runner: any ``concurrent.futures.Executor``, results on disk as they finish.

A *task* is a picklable top-level function::

    task(run_index: int, map_seed: int, noise_seed: int, **params) -> dict[str, RunRecord | RunFailure]

returning one entry per estimator variant. A variant that fails inside a run is returned
as a :class:`RunFailure` (see :func:`call_variant`); an exception escaping the task is
recorded as a failure of every variant of that run, and the sweep goes on.

Work units. By default one unit is one run (the task runs every variant). With
``per_variant=True`` a unit is one (run, variant) pair: the task is called with the extra
keyword ``only=(variant,)`` and must then return (at least) that variant, computed from the
run's seeds alone exactly as in a whole run. A sweep interrupted in the middle of a run then
keeps the variants that finished (resume runs the missing pairs only), and a pool balances
long variants over its workers.

Seeds. Run ``k`` of a sweep with base seed ``s`` gets
``map_seed, noise_seed = np.random.SeedSequence(s, spawn_key=(k,)).generate_state(2)``
(two uint32 words), see :func:`run_seeds`: independent streams for every run and role,
no collision between runs, and a run's seeds do not depend on the number of runs (a sweep
can be extended). ``fixed_map=True`` gives every run the map seed of run 0.

Folder layout: :mod:`fejgraph.io.results` (``sweep.json``, ``runs/<variant>/run_<k>.npz``,
``run_<k>.failed.json``, ``run_<k>.partial.npz``, ``summary.json``); its atomic writers and
validated readers are the only way files are written and read here. Files are written by the
calling process as each unit's future completes (workers need no shared file system). Exactly
one of ``run_<k>.npz`` / ``run_<k>.failed.json`` exists per variant and finished run; a resumed
sweep runs again every unit whose file cannot be read, with a warning naming it.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import shutil
import signal
import sys
import time
import traceback as tb
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from fejgraph.errors import DataFormatError, FejgraphError
from fejgraph.io.results import (Unreadable, check_output_dir, jsonable, load_failures, load_partials, load_runs, read_failure, read_json,
                                 read_run, run_path, write_json, write_run)
from fejgraph.metrics import RunRecord, summarize_runs

__all__ = [
    "ResumeError",
    "SweepError",
    "check_sweep_settings",
    "MAX_RUNS",
    "MAX_WORKERS",
    "RunFailure",
    "SweepResult",
    "resumable_config",
    "check_fresh_folder",
    "check_sweep_folder",
    "call_variant",
    "run_seeds",
    "source_fingerprint",
    "run_sweep",
    "exit_with_parent",
    "load_runs",
    "load_failures",
    "load_partials",
    "until_failure",
    "RunAborted",
    "summarize_dir",
    "saved_config",
    "warn_unreadable",
    "write_summary",
]

SUMMARY_KEYS = ("anees", "anees_rot", "anees_pos", "rmse_rot_deg", "rmse_pos_m",
                "step_ms_median", "step_ms_p95")


@dataclass(frozen=True)
class RunFailure:
    """A variant (or a whole task) that raised in a run: ``error`` = ``"Type: message"``;
    ``partial``: the steps completed before it raised, when the run loop kept them
    (:class:`RunAborted`), saved as ``run_<k>.partial.npz`` beside ``run_<k>.failed.json``."""

    error: str
    traceback: str
    partial: RunRecord | None = None

    @classmethod
    def from_exception(cls, exc: BaseException) -> "RunFailure":
        return cls(f"{type(exc).__name__}: {exc}", "".join(tb.format_exception(exc)), getattr(exc, "partial", None))


class RunAborted(FejgraphError, RuntimeError):
    """A back end raised at a frame; names the frame, the time into the run and the cause, and
    carries the steps before it (``partial``, a :class:`RunRecord` of ``frame`` steps, or None)."""

    def __init__(self, frame: int, frames: int, t_s: float, cause: BaseException, partial: RunRecord | None = None):
        super().__init__(f"frame {frame} of {frames} (t = {t_s:.1f} s): {type(cause).__name__}: {cause}")
        self.frame, self.frames, self.t_s, self.cause, self.partial = frame, frames, t_s, cause, partial

    def __reduce__(self):  # picklable across processes, with its fields
        return (type(self), (self.frame, self.frames, self.t_s, self.cause, self.partial))


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: runs executed now, skipped (resume), failures, summary."""

    out_dir: Path
    executed: list[int]
    skipped: list[int]
    failures: dict[str, list[int]]
    summary: dict


def call_variant(fn: Callable[..., RunRecord], *args, **kwargs) -> RunRecord | RunFailure:
    """``fn(*args, **kwargs)``, or a :class:`RunFailure` with its traceback if it raises.

    For use inside a task so that one failing variant does not take the others down.
    """
    try:
        return fn(*args, **kwargs)
    except Exception as exc:  # noqa: BLE001 - recorded with traceback, by design
        return RunFailure.from_exception(exc)


def source_fingerprint() -> dict:
    """``{"source_sha256", "files"}``: a SHA-256 over the ``.py`` files of the packages that make
    the results (``fejgraph``, ``custom_factors``, ``sims``; relative path and content, in path
    order). Stored in ``sweep.json``; a resumed sweep warns when it differs (see :func:`run_sweep`)."""
    import hashlib
    import importlib.util

    h, n = hashlib.sha256(), 0
    for pkg in ("fejgraph", "custom_factors", "sims"):
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            continue
        root = Path(next(iter(spec.submodule_search_locations)))
        for f in sorted(root.rglob("*.py")):
            h.update(f"{pkg}/{f.relative_to(root).as_posix()}\0".encode())
            h.update(f.read_bytes())
            n += 1
    return {"source_sha256": h.hexdigest(), "files": n}


def run_seeds(seed: int, k: int, fixed_map: bool = False) -> tuple[int, int]:
    """``(map_seed, noise_seed)`` of run ``k``: ``SeedSequence(seed, spawn_key=(k,))``'s first two words."""
    if seed < 0 or k < 0:
        raise SweepError(f"seed and run index must be >= 0, got {seed} and {k}")
    map_seed, noise_seed = (int(x) for x in np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(2))
    if fixed_map:
        map_seed = int(np.random.SeedSequence(seed, spawn_key=(0,)).generate_state(2)[0])
    return map_seed, noise_seed


# ---------------------------------------------------------------------------- files

def _save_record(out_dir: Path, variant: str, rec: RunRecord) -> None:
    write_run(run_path(out_dir, variant, rec.run_index), rec, rec.run_index)
    run_path(out_dir, variant, rec.run_index, "failed").unlink(missing_ok=True)
    run_path(out_dir, variant, rec.run_index, "partial").unlink(missing_ok=True)


def _save_failure(out_dir: Path, variant: str, k: int, seeds: tuple[int, int], fail: RunFailure,
                  scope: str) -> None:
    part = run_path(out_dir, variant, k, "partial")
    if scope == "task":  # a task-wide failure: a partial record could belong to any one variant
        fail = RunFailure(fail.error, fail.traceback)
    steps = len(fail.partial) if fail.partial is not None else None
    if steps:
        fail.partial.run_index, fail.partial.map_seed, fail.partial.noise_seed = k, seeds[0], seeds[1]
        write_run(part, fail.partial, k)
    else:
        part.unlink(missing_ok=True)
    write_json(run_path(out_dir, variant, k, "failed"),
               {"variant": variant, "run_index": k, "map_seed": seeds[0], "noise_seed": seeds[1], "scope": scope,
                "error": fail.error, "completed_steps": steps, "traceback": fail.traceback})
    run_path(out_dir, variant, k).unlink(missing_ok=True)


def until_failure(partials: list[RunRecord]) -> dict | None:
    """Pooled over every completed (run, step) of the failed runs: ``anees``, ``anees_rot``,
    ``anees_pos`` (means of the per-step NEES; unlike :func:`fejgraph.metrics.summarize_runs`,
    which averages over runs then time, longer runs weigh more), ``runs``, ``steps`` and
    ``nonfinite`` (steps whose NEES is not finite, e.g. a singular covariance just before the
    failure; left out of the means); None without partial runs."""
    from fejgraph.metrics import nees, nees_pos_world, nees_rot, pose_errors

    recs = [r for r in partials if len(r)]
    if not recs:
        return None
    xi = [pose_errors(r.T_est, r.T_true) for r in recs]
    e = np.concatenate([nees(x, r.P) for x, r in zip(xi, recs)])
    e_rot = np.concatenate([nees_rot(x, r.P) for x, r in zip(xi, recs)])
    e_pos = np.concatenate([nees_pos_world(r.T_est, r.T_true, r.P) for r in recs])
    ok = np.isfinite(e) & np.isfinite(e_rot) & np.isfinite(e_pos)
    mean = (lambda x: float(x[ok].mean())) if ok.any() else (lambda x: None)
    return {"runs": len(recs), "steps": int(e.size), "nonfinite": int((~ok).sum()), "anees": mean(e),
            "anees_rot": mean(e_rot), "anees_pos": mean(e_pos)}


def summarize_dir(out_dir: str | Path, variants: Iterable[str] | None = None,
                  runs: Iterable[int] | None = None, unreadable: list | None = None) -> dict[str, dict | None]:
    """:func:`fejgraph.metrics.summarize_runs` for every variant on disk (None if no run succeeded);
    ``unreadable``: see :func:`fejgraph.io.results.load_runs`."""
    recs = load_runs(out_dir, variants, runs, unreadable)
    return {v: (summarize_runs(r) if r else None) for v, r in recs.items()}


def saved_config(out_dir: str | Path, unreadable: list | None = None) -> dict:
    """The ``config`` of ``OUT/sweep.json``, else of ``OUT/summary.json``, else ``{}``. A file that
    cannot be read raises :class:`DataFormatError`, or with ``unreadable`` is recorded there and skipped."""
    for name in ("sweep.json", "summary.json"):
        path = Path(out_dir) / name
        if path.exists():
            try:
                cfg = read_json(path).get("config", {})
                if not isinstance(cfg, dict):
                    raise DataFormatError(path, None, "config", "not a JSON object")
                return cfg
            except DataFormatError as exc:
                if unreadable is None:
                    raise
                unreadable.append(Unreadable(path, exc.reason))
    return {}


def warn_unreadable(out_dir: str | Path, unreadable: Sequence[Unreadable]) -> list[dict]:
    """Warn once per file that could not be read (it is left out); returns them as JSON entries
    ``{"file": path relative to out_dir, "reason"}``."""
    out = []
    for u in unreadable:
        try:
            rel = Path(u.path).relative_to(out_dir).as_posix()
        except ValueError:
            rel = str(u.path)
        warnings.warn(f"{u.path}: {u.reason}; left out", stacklevel=3)
        out.append({"file": rel, "reason": u.reason})
    return out


def write_summary(out_dir: str | Path, config: Mapping | None = None, variants: Iterable[str] | None = None,
                  runs: Iterable[int] | None = None) -> dict:
    """Summarize the runs on disk and write ``OUT/summary.json``; returns what was written.

    ``config`` defaults to the one in ``OUT/sweep.json`` (or an existing ``summary.json``),
    so a report can regenerate the summary from disk alone. Layout::

        {"config": {...},
         "variants": {NAME: {"anees", "anees_rot", "anees_pos", "rmse_rot_deg", "rmse_pos_m",
                             "step_ms_median", "step_ms_p95", "runs_ok", "runs_failed"}},
         "details": {NAME: {"n_steps", "truncated", "note", "nees_band_95", "failures": [...],
                            "until_failure": {"runs", "steps", "anees", ...} | null,
                            "spurious_information": {"median", "max"} | null}},
         "unreadable": [{"file", "reason"}, ...]}

    ``spurious_information``: the observability monitor's injected information per marginalization
    (:mod:`fejgraph.observability`), the median over runs of each run's median and the maximum.
    ``until_failure`` pools the steps that failed runs completed before they raised (see
    :func:`until_failure`); the main metrics are over successful runs only. A file that cannot
    be read is left out with a warning naming it, and listed under ``unreadable``.

    Metrics of a variant without a successful run, and non-finite values, are ``null``.
    """
    out_dir = Path(out_dir)
    bad: list[Unreadable] = []
    if config is None:
        config = saved_config(out_dir, bad)
    sums = summarize_dir(out_dir, variants, runs, bad)
    fails = load_failures(out_dir, variants, runs, bad)
    partials = load_partials(out_dir, variants, runs, bad)
    result: dict = {"config": config, "variants": {}, "details": {}}
    for v in sorted(set(sums) | set(fails)):
        s, f = sums.get(v), fails.get(v, [])
        entry = {k: (s[k] if s else None) for k in SUMMARY_KEYS}
        entry["runs_ok"] = s["n_runs"] if s else 0
        entry["runs_failed"] = len(f)
        result["variants"][v] = entry
        result["details"][v] = {
            "n_steps": s["n_steps"] if s else 0,
            "truncated": s["truncated"] if s else False,
            "note": s["note"] if s else "no successful run",
            "nees_band_95": list(s["band"]["nees"]) if s else None,
            "failures": [{"run_index": x.get("run_index"), "scope": x.get("scope"), "error": x.get("error"),
                          "completed_steps": x.get("completed_steps")} for x in f],
            "until_failure": until_failure(partials.get(v, [])),
            "spurious_information": ({"median": s["spurious_info_median"], "max": s["spurious_info_max"]}
                                     if s and "spurious_info_median" in s else None),
        }
    result["unreadable"] = warn_unreadable(out_dir, bad)
    result = jsonable(result)
    write_json(out_dir / "summary.json", result)
    return result


# ---------------------------------------------------------------------------- execution

def _execute(task: Callable, k: int, map_seed: int, noise_seed: int, params: dict,
             only: tuple[str, ...] | None = None) -> dict | RunFailure:
    """Worker side: run the task (``only``: the variants of a per-variant unit); an exception
    escaping it becomes one RunFailure."""
    try:
        if only is not None:
            return task(k, map_seed, noise_seed, only=only, **params)
        return task(k, map_seed, noise_seed, **params)
    except Exception as exc:  # noqa: BLE001 - recorded with traceback, by design
        return RunFailure.from_exception(exc)


def _record(out_dir: Path, k: int, seeds: tuple[int, int], outcome: Any, variants: Sequence[str]) -> list[str]:
    """Write one finished run; returns the variants that failed."""
    if isinstance(outcome, RunFailure):
        for v in variants:
            _save_failure(out_dir, v, k, seeds, outcome, scope="task")
        return list(variants)
    if not isinstance(outcome, Mapping):
        fail = RunFailure(f"TypeError: task returned {type(outcome).__name__}, expected dict[str, RunRecord]", "")
        return _record(out_dir, k, seeds, fail, variants)
    failed = []
    for v in list(variants) + [v for v in outcome if v not in variants]:
        item = outcome.get(v)
        if isinstance(item, RunRecord):
            item.run_index, item.map_seed, item.noise_seed = k, seeds[0], seeds[1]
            _save_record(out_dir, v, item)
            continue
        if not isinstance(item, RunFailure):
            what = "no result" if item is None else f"a {type(item).__name__}"
            item = RunFailure(f"TypeError: task returned {what} for variant {v!r}", "")
        _save_failure(out_dir, v, k, seeds, item, scope="variant")
        failed.append(v)
    return failed


def _readable(path: Path, read: Callable[[Path], Any]) -> bool:
    """Whether ``path`` exists and reads back; a file that does not is reported, to be run again."""
    if not path.exists():
        return False
    try:
        read(path)
        return True
    except DataFormatError as exc:
        warnings.warn(f"{path}: {exc.reason}; running it again", stacklevel=4)
        return False


def _is_done(out_dir: Path, k: int, variants: Sequence[str], retry_failed: bool) -> bool:
    """Every variant of run ``k`` has a readable run file (or, unless ``retry_failed``, failure record)."""
    done = True
    for v in variants:  # no short cut: every unreadable file is reported
        if not (_readable(run_path(out_dir, v, k), read_run)
                or (not retry_failed and _readable(run_path(out_dir, v, k, "failed"), read_failure))):
            done = False
    return done


class SweepError(FejgraphError, ValueError):
    """A sweep cannot start as asked (a count out of range, an unusable scheduler, a folder in use)."""


class ResumeError(SweepError):
    """A folder cannot be resumed as asked: nothing to resume, another study's sweep, or other settings."""


#: Most runs of one sweep (the papers use 20 and 50), and most local worker processes.
MAX_RUNS, MAX_WORKERS = 10_000, 256


def check_sweep_settings(n_runs: int, seed: int, workers: int | None = None, scheduler: str | None = None) -> None:
    """Raise :class:`SweepError` naming the first of these out of range: ``n_runs`` in
    ``[1, MAX_RUNS]``, ``seed >= 0`` (an integer), ``workers`` in ``[1, MAX_WORKERS]`` (None: the
    core count) and ``scheduler`` of the form ``tcp://HOST:PORT`` (any ``scheme://``)."""
    import numbers
    from urllib.parse import urlsplit

    for name, v, lo, hi in (("runs", n_runs, 1, MAX_RUNS), ("workers", workers, 1, MAX_WORKERS), ("seed", seed, 0, None)):
        if v is None and name == "workers":
            continue
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo or (hi is not None and v > hi):
            rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
            raise SweepError(f"{name} must be an integer {rng}, got {v!r}")
    if scheduler is not None:
        try:
            u = urlsplit(str(scheduler))
            ok = bool(u.scheme and u.hostname and u.port)
        except ValueError:
            ok = False
        if not ok:
            raise SweepError(f"scheduler address {scheduler!r} is not of the form tcp://HOST:PORT")


def _dask_client(address: str):
    """A ``distributed.Client`` connected to ``address``, or :class:`SweepError` saying why not."""
    try:
        from distributed import Client  # extra "dist"
    except ImportError as exc:
        raise SweepError(f"a Dask scheduler needs the extra 'dist' (pip install -e \".[dist]\"): {exc}") from None
    try:
        return Client(address)
    except (OSError, TimeoutError) as exc:
        raise SweepError(f"cannot reach the Dask scheduler at {address}: {' '.join(str(exc).split())}") from None


def resumable_config(out_dir: str | Path, experiment: str | None = None) -> dict:
    """The ``config`` of the sweep saved in ``out_dir`` (its ``sweep.json``), checked to be one of
    ``experiment`` (if given). Raises :class:`ResumeError` when there is nothing to resume (no folder,
    no ``sweep.json``) or the folder holds another study; :class:`DataFormatError` if ``sweep.json``
    cannot be read. Nothing is written."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ResumeError(f"nothing to resume in {out_dir}: no such folder")
    sweep_file = out_dir / "sweep.json"
    if not sweep_file.is_file():
        raise ResumeError(f"nothing to resume in {out_dir}: no sweep.json, so the sweep's settings are unknown "
                          "(start a new folder, or replace this one with overwrite)")
    cfg = read_json(sweep_file).get("config")
    if not isinstance(cfg, dict) or not isinstance(cfg.get("montecarlo"), dict):
        raise DataFormatError(sweep_file, None, "config", "no Monte-Carlo sweep configuration")
    held = cfg.get("experiment")
    if experiment is not None and held != experiment:
        raise ResumeError(f"{out_dir} holds a {held!r} sweep, not a {experiment!r} one ({sweep_file}); "
                          "resume it with its own command, or choose another folder")
    return cfg


def check_fresh_folder(out_dir: str | Path, overwrite: bool = False) -> None:
    """Refuse (:class:`ResumeError`) to start a sweep in a folder that already holds one (a
    ``sweep.json`` or run files, of any study) unless ``overwrite``."""
    out_dir = Path(out_dir)
    runs = out_dir / "runs"
    has_runs = runs.is_dir() and any(runs.rglob("run_*"))
    if overwrite or not (has_runs or (out_dir / "sweep.json").exists()):
        return
    try:
        held = read_json(out_dir / "sweep.json").get("config", {}).get("experiment")
    except (DataFormatError, AttributeError):
        held = None
    what = f"a {held!r} sweep" if held else ("runs" if has_runs else "a sweep")
    raise ResumeError(f"{out_dir} already holds {what}: continue it with resume (--resume) or replace it "
                      "with overwrite (--overwrite)")


def check_sweep_folder(out_dir: str | Path, experiment: str | None, resume: bool = False,
                       overwrite: bool = False) -> None:
    """Everything about ``out_dir`` a sweep checks before it runs, with nothing written: with
    ``resume``, :func:`resumable_config`; else :func:`check_fresh_folder`; and that files can be
    written there (:func:`fejgraph.io.results.check_output_dir`)."""
    if resume:
        resumable_config(out_dir, experiment)
    else:
        check_fresh_folder(out_dir, overwrite)
    check_output_dir(out_dir)


def _flat(d: Any, prefix: str = "") -> dict:
    """``{"a.b": leaf}`` of nested dicts (lists and other values are leaves)."""
    if not isinstance(d, dict):
        return {prefix.rstrip("."): d}
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {f"{prefix}{k}": v})
    return out


def _check_same_sweep(sweep_file: Path, old: dict, seed: int, fixed_map: bool, params: dict,
                      may_change: Sequence[str]) -> None:
    """Raise :class:`ResumeError` naming every setting that differs from the saved sweep's, except
    the ``params`` entries ``may_change`` (dotted paths, e.g. ``"variants"``, ``"study.clones"``)."""
    diffs = [f"{name}={old.get(name)!r} there, {new!r} now" for name, new in (("seed", seed), ("fixed_map", fixed_map))
             if old.get(name, new) != new]
    a, b = _flat(jsonable(old.get("params") or {})), _flat(jsonable(params))
    for key in sorted(set(a) | set(b)):
        if key not in may_change and a.get(key) != b.get(key):
            diffs.append(f"{key}={a.get(key)!r} there, {b.get(key)!r} now")
    if diffs:
        raise ResumeError(f"{sweep_file}: the sweep there has other settings ({'; '.join(diffs)}); resume with "
                          "the same settings, or start a new folder")


#: One unit of work: a run index and the variants it computes (None: every variant of the task).
_Unit = tuple[int, "tuple[str, ...] | None"]


def _work_units(out_dir: Path, n_runs: int, variants: Sequence[str], resume: bool, retry_failed: bool,
                per_variant: bool) -> list[_Unit]:
    """The units still to run (module docstring: work units), in run order."""
    if not per_variant:
        return [(k, None) for k in range(n_runs) if not (resume and _is_done(out_dir, k, variants, retry_failed))]
    return [(k, (v,)) for k in range(n_runs) for v in variants
            if not (resume and _is_done(out_dir, k, [v], retry_failed))]


def _progress(total: int, enabled: bool | None, what: str = "runs"):
    from tqdm.auto import tqdm

    disable = (not sys.stderr.isatty()) if enabled is None else (not enabled)
    return tqdm(total=total, desc=f"Monte-Carlo {what}", unit=what[:-1], disable=disable, file=sys.stderr,
                dynamic_ncols=True)


def run_sweep(task: Callable[..., Mapping[str, RunRecord | RunFailure]], out_dir: str | Path, *,
              variants: Sequence[str], n_runs: int, seed: int, params: Mapping | None = None,
              config: Mapping | None = None, workers: int | None = None,
              executor: cf.Executor | None = None, scheduler_address: str | None = None,
              resume: bool = False, retry_failed: bool = False, overwrite: bool = False,
              fixed_map: bool = False, progress: bool | None = None, per_variant: bool = False,
              resume_may_change: Sequence[str] = ("variants",)) -> SweepResult:
    """Run ``n_runs`` Monte-Carlo runs of ``task`` and write runs and summary under ``out_dir``.

    Args:
        task: picklable top-level ``task(k, map_seed, noise_seed, **params)`` returning
            ``{variant: RunRecord | RunFailure}``.
        variants: the variant names the task produces (what a finished run must contain).
        n_runs: number of runs.
        seed: base seed (see :func:`run_seeds`).
        params: keyword arguments passed to every task call.
        config: the experiment's configuration, saved in ``sweep.json`` and ``summary.json``
            (the sweep adds a ``"montecarlo"`` entry with seed, runs and per-run seeds).
        workers: local process count (default ``os.cpu_count()``); ``1`` runs inline. The pool's
            workers exit when this process dies, even by SIGKILL (:func:`exit_with_parent`).
        executor: any ``concurrent.futures.Executor``; it is not shut down here.
        scheduler_address: ``tcp://HOST:PORT`` of a Dask scheduler (extra ``dist``); the
            sweep runs on ``distributed.Client(address).get_executor()``.
        resume: continue the sweep in ``out_dir``: it must hold a ``sweep.json`` of the same
            ``config["experiment"]``, seed and ``params`` (but those of ``resume_may_change``, dotted
            paths into ``params``: variant lists, since each variant's runs depend on the seeds
            alone; ``n_runs`` may grow), else :class:`ResumeError` before anything is written.
            Units whose files read back for every variant are skipped (failures count as finished
            unless ``retry_failed``); a file that cannot be read is run again, with a warning.
            Without ``resume`` a folder that holds a sweep (``sweep.json`` or runs) is refused
            unless ``overwrite`` (which deletes ``out_dir/runs`` first).
        fixed_map: same map seed for every run.
        progress: tqdm bar (units done, failures, ETA); default on only if stderr is a TTY.
        per_variant: one unit of work per (run, variant) instead of per run; the task must
            accept ``only=(variant,)`` (module docstring: work units).

    Returns a :class:`SweepResult`; ``summary`` is what was written to ``summary.json``
    (all runs ``0..n_runs-1`` of ``variants`` on disk, so a resumed sweep summarizes all).

    On KeyboardInterrupt the pending runs are cancelled, every finished run is kept on disk,
    and the KeyboardInterrupt is re-raised. A broken process pool (a worker died, e.g. a
    segfault) stops the sweep with ``RuntimeError`` after writing what finished; resume it.
    """
    out_dir = Path(out_dir)
    variants = list(variants)
    if not variants:
        raise SweepError("run_sweep needs at least one variant name")
    check_sweep_settings(n_runs, seed, workers if executor is None and scheduler_address is None else None,
                         scheduler_address if executor is None else None)
    params = dict(params or {})
    sweep_file = out_dir / "sweep.json"
    experiment = (config or {}).get("experiment")
    if resume:
        old = resumable_config(out_dir, experiment).get("montecarlo", {})
        _check_same_sweep(sweep_file, old, seed, fixed_map, params, resume_may_change)
        code = source_fingerprint()
        if old.get("code", {}).get("source_sha256") not in (None, code["source_sha256"]):
            warnings.warn(f"{sweep_file}: resuming with source code different from the code that started the "
                          f"sweep (fejgraph, custom_factors, sims: sha256 {code['source_sha256'][:12]} vs "
                          f"{old['code']['source_sha256'][:12]}); runs made by either are mixed", stacklevel=2)
    else:
        check_fresh_folder(out_dir, overwrite)
    client = _dask_client(scheduler_address) if executor is None and scheduler_address is not None else None
    try:  # nothing was written before this point
        if not resume and overwrite and (out_dir / "runs").exists():
            shutil.rmtree(out_dir / "runs")
        seeds = {k: run_seeds(seed, k, fixed_map) for k in range(n_runs)}
        full_config = dict(config or {})
        full_config["montecarlo"] = {
            "seed": seed, "n_runs": n_runs, "fixed_map": fixed_map, "variants": variants, "params": params,
            "unit": "variant" if per_variant else "run",
            "seeding": "map_seed, noise_seed = SeedSequence(seed, spawn_key=(k,)).generate_state(2)",
            "run_seeds": [{"run_index": k, "map_seed": m, "noise_seed": s} for k, (m, s) in seeds.items()],
            "code": source_fingerprint(),
        }
        out_dir.mkdir(parents=True, exist_ok=True)
        write_json(sweep_file, {"config": full_config})
        units = _work_units(out_dir, n_runs, variants, resume, retry_failed, per_variant)
    except BaseException:
        if client is not None:
            client.close()
        raise
    todo_set = {k for k, _ in units}
    skipped = [k for k in range(n_runs) if k not in todo_set]
    executed: set[int] = set()
    failures: dict[str, list[int]] = {v: [] for v in variants}

    def finish(unit: _Unit, outcome: Any) -> None:
        k, only = unit
        for v in _record(out_dir, k, seeds[k], outcome, list(only) if only else variants):
            failures.setdefault(v, []).append(k)
        executed.add(k)

    own_executor, completed = None, False
    bar = _progress(len(units), progress, "variant runs" if per_variant else "runs")
    try:
        if client is not None:
            own_executor = executor = client.get_executor()
        elif executor is None and (workers or os.cpu_count() or 1) > 1 and len(units) > 1:
            n_proc = min(workers or os.cpu_count() or 1, len(units))
            ctx = mp.get_context()  # fork or spawn: the workers are our children; forkserver: its
            parent = os.getpid() if ctx.get_start_method() in ("fork", "spawn") else None
            own_executor = executor = cf.ProcessPoolExecutor(max_workers=n_proc, mp_context=ctx,
                                                             initializer=exit_with_parent, initargs=(parent,))
        if executor is None:
            for unit in units:
                finish(unit, _execute(task, unit[0], *seeds[unit[0]], params, unit[1]))
                _tick(bar, failures)
        else:
            _run_pool(executor, task, units, seeds, params, finish, lambda: _tick(bar, failures))
        completed = True
    finally:
        bar.close()
        if isinstance(own_executor, cf.ProcessPoolExecutor):
            own_executor.shutdown(wait=completed, cancel_futures=True)
        elif own_executor is not None:
            own_executor.shutdown(wait=completed)
        if client is not None:
            client.close()
    summary = write_summary(out_dir, full_config, variants, range(n_runs))
    return SweepResult(out_dir, sorted(executed), skipped, {v: sorted(x) for v, x in failures.items()}, summary)


def exit_with_parent(expected_parent: int | None = None, poll_s: float = 1.0) -> None:
    """Make this (worker) process exit when its parent dies, even by SIGKILL; a pool initializer.

    On Linux the kernel sends SIGKILL at the parent's death (``prctl(PR_SET_PDEATHSIG)``); on
    every system a daemon thread also polls ``os.getppid()`` every ``poll_s`` and exits when the
    process has been re-parented. ``expected_parent``: the pid the parent had (None: the parent
    now), so that a parent that died before this ran is seen too. (A pool's workers otherwise
    block forever on the call queue, whose write end they hold themselves.) Dask workers are the
    cluster's to manage."""
    import threading

    parent = os.getppid() if expected_parent is None else int(expected_parent)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            PR_SET_PDEATHSIG = 1
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl: the polling thread alone
            pass
    if os.getppid() != parent:  # died before the death signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _tick(bar, failures: dict[str, list[int]]) -> None:
    bar.update(1)
    bar.set_postfix(failed=len({k for ks in failures.values() for k in ks}), refresh=False)


def _run_pool(executor: cf.Executor, task: Callable, units: list[_Unit], seeds: dict, params: dict,
              finish: Callable[[_Unit, Any], None], tick: Callable[[], None]) -> None:
    futures = {executor.submit(_execute, task, u[0], *seeds[u[0]], params, u[1]): u for u in units}
    handled: set[cf.Future] = set()
    try:
        for fut in cf.as_completed(futures):
            handled.add(fut)
            unit = futures[fut]
            try:
                outcome = fut.result()
            except cf.process.BrokenProcessPool as exc:
                raise RuntimeError(f"the process pool broke while running run {unit[0]} (a worker died); finished "
                                   "runs are on disk, resume the sweep with resume=True") from exc
            except Exception as exc:  # noqa: BLE001 - e.g. a pickling error or a lost Dask worker
                outcome = RunFailure.from_exception(exc)
            finish(unit, outcome)
            tick()
    except BaseException:
        for fut in futures:
            fut.cancel()
        # keep what already finished but was not written yet
        for fut, unit in futures.items():
            if fut in handled or not fut.done() or fut.cancelled():
                continue
            try:
                outcome = fut.result(timeout=0)
            except BaseException:  # noqa: BLE001 - interrupted or broken: not a finished run
                continue
            finish(unit, outcome)
        raise
