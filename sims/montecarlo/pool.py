"""Where the units run: the worker-side call, a pool (any ``concurrent.futures.Executor``, a Dask
scheduler's), and workers that exit with the process that started them."""
from __future__ import annotations

import concurrent.futures as cf
import os
import signal
import sys
import time
from typing import Any, Callable

from sims.montecarlo.files import Unit
from sims.montecarlo.outcomes import RunFailure, SweepError

__all__ = ["execute_unit", "run_pool", "dask_client", "exit_with_parent"]


def execute_unit(task: Callable, k: int, map_seed: int, noise_seed: int, params: dict,
                 only: tuple[str, ...] | None = None) -> dict | RunFailure:
    """Worker side: run the task (``only``: the variants of a per-variant unit); an exception
    escaping it becomes one RunFailure."""
    try:
        if only is not None:
            return task(k, map_seed, noise_seed, only=only, **params)
        return task(k, map_seed, noise_seed, **params)
    except Exception as exc:  # noqa: BLE001 - recorded with traceback, by design
        return RunFailure.from_exception(exc)


def dask_client(address: str):
    """A ``distributed.Client`` connected to ``address``, or :class:`SweepError` saying why not."""
    try:
        from distributed import Client  # extra "dist"
    except ImportError as exc:
        raise SweepError(f"a Dask scheduler needs the extra 'dist' (pip install -e \".[dist]\"): {exc}") from None
    try:
        return Client(address)
    except (OSError, TimeoutError) as exc:
        raise SweepError(f"cannot reach the Dask scheduler at {address}: {' '.join(str(exc).split())}") from None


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


def run_pool(executor: cf.Executor, task: Callable, units: list[Unit], seeds: dict, params: dict,
             finish: Callable[[Unit, Any], None], tick: Callable[[], None]) -> None:
    futures = {executor.submit(execute_unit, task, u[0], *seeds[u[0]], params, u[1]): u for u in units}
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
