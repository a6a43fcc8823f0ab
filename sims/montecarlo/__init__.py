"""Monte-Carlo runner: any ``concurrent.futures.Executor``, results on disk as they finish.

Modules: :mod:`.sweep` (:func:`run_sweep`), :mod:`.seeds`, :mod:`.pool` (where units run), :mod:`.files`
(run files written and read back), :mod:`.checks` (before anything is written), :mod:`.summary`
(``summary.json``) and :mod:`.outcomes` (what runs return or raise).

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

from fejgraph.io.results import load_failures, load_partials, load_runs
from sims.montecarlo.checks import (MAX_RUNS, MAX_WORKERS, check_fresh_folder, check_sweep_folder, check_sweep_settings,
                                    resumable_config)
from sims.montecarlo.outcomes import ResumeError, RunAborted, RunFailure, SweepError, SweepResult, call_variant
from sims.montecarlo.pool import exit_with_parent
from sims.montecarlo.seeds import run_seeds, source_fingerprint
from sims.montecarlo.summary import (SUMMARY_KEYS, saved_config, summarize_dir, until_failure, warn_unreadable,
                                     write_summary)
from sims.montecarlo.sweep import run_sweep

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
    "SUMMARY_KEYS",
]
