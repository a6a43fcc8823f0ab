"""The sweep: seeds and ``sweep.json`` written, the units still to run on a pool (or inline) with a
progress bar, each written as it finishes, then the summary (the package docstring)."""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import shutil
import sys
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from fejgraph.io.results import write_json
from fejgraph.metrics import RunRecord
from sims.montecarlo.checks import check_fresh_folder, check_same_sweep, check_sweep_settings, resumable_config
from sims.montecarlo.files import Unit, record_outcome, work_units
from sims.montecarlo.outcomes import RunFailure, SweepError, SweepResult
from sims.montecarlo.pool import dask_client, execute_unit, exit_with_parent, run_pool
from sims.montecarlo.seeds import run_seeds, source_fingerprint
from sims.montecarlo.summary import write_summary

__all__ = ["run_sweep"]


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
            accept ``only=(variant,)`` (:mod:`sims.montecarlo`: work units).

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
        check_same_sweep(sweep_file, old, seed, fixed_map, params, resume_may_change)
        code = source_fingerprint()
        if old.get("code", {}).get("source_sha256") not in (None, code["source_sha256"]):
            warnings.warn(f"{sweep_file}: resuming with source code different from the code that started the "
                          f"sweep (fejgraph, custom_factors, sims: sha256 {code['source_sha256'][:12]} vs "
                          f"{old['code']['source_sha256'][:12]}); runs made by either are mixed", stacklevel=2)
    else:
        check_fresh_folder(out_dir, overwrite)
    client = dask_client(scheduler_address) if executor is None and scheduler_address is not None else None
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
        units = work_units(out_dir, n_runs, variants, resume, retry_failed, per_variant)
    except BaseException:
        if client is not None:
            client.close()
        raise
    todo_set = {k for k, _ in units}
    skipped = [k for k in range(n_runs) if k not in todo_set]
    executed: set[int] = set()
    failures: dict[str, list[int]] = {v: [] for v in variants}

    def finish(unit: Unit, outcome: Any) -> None:
        k, only = unit
        for v in record_outcome(out_dir, k, seeds[k], outcome, list(only) if only else variants):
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
                finish(unit, execute_unit(task, unit[0], *seeds[unit[0]], params, unit[1]))
                _tick(bar, failures)
        else:
            run_pool(executor, task, units, seeds, params, finish, lambda: _tick(bar, failures))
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


def _tick(bar, failures: dict[str, list[int]]) -> None:
    bar.update(1)
    bar.set_postfix(failed=len({k for ks in failures.values() for k in ks}), refresh=False)
