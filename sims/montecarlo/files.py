"""The run files of a sweep: one finished unit written (a run, or its failure and partial run), and the
units still to run read back from the folder."""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from fejgraph.errors import DataFormatError
from fejgraph.io.results import read_failure, read_run, run_path, write_json, write_run
from fejgraph.metrics import RunRecord
from sims.montecarlo.outcomes import RunFailure

__all__ = ["Unit", "record_outcome", "work_units"]

#: One unit of work: a run index and the variants it computes (None: every variant of the task).
Unit = tuple[int, "tuple[str, ...] | None"]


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


def record_outcome(out_dir: Path, k: int, seeds: tuple[int, int], outcome: Any,
                   variants: Sequence[str]) -> list[str]:
    """Write one finished run; returns the variants that failed."""
    if isinstance(outcome, RunFailure):
        for v in variants:
            _save_failure(out_dir, v, k, seeds, outcome, scope="task")
        return list(variants)
    if not isinstance(outcome, Mapping):
        fail = RunFailure(f"TypeError: task returned {type(outcome).__name__}, expected dict[str, RunRecord]", "")
        return record_outcome(out_dir, k, seeds, fail, variants)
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


def work_units(out_dir: Path, n_runs: int, variants: Sequence[str], resume: bool, retry_failed: bool,
               per_variant: bool) -> list[Unit]:
    """The units still to run (:mod:`sims.montecarlo`: work units), in run order."""
    if not per_variant:
        return [(k, None) for k in range(n_runs) if not (resume and _is_done(out_dir, k, variants, retry_failed))]
    return [(k, (v,)) for k in range(n_runs) for v in variants
            if not (resume and _is_done(out_dir, k, [v], retry_failed))]
