"""Frame progress bars for long single runs (tqdm on stderr: frames done, rate, ETA).

Off by default, so library calls and tests print nothing. A command turns them on for its own
process with :func:`frame_progress` (default: on when stderr is a terminal); every frame loop of
a run (VO, VINS, EuRoC VIO, EqVIO, KITTI) wraps its frames in :func:`frames`, which shows one bar
per run, labelled by the innermost :func:`run_label`. Worker processes forked from that process
show none (the setting records the process id that made it).
"""
from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Iterable, Iterator, TypeVar

T = TypeVar("T")

_ENABLED_PID: ContextVar[int | None] = ContextVar("fejgraph_frame_progress_pid", default=None)
_LABEL: ContextVar[str] = ContextVar("fejgraph_frame_progress_label", default="frames")


def enabled() -> bool:
    """Whether :func:`frames` shows a bar here (turned on by :func:`frame_progress` in this process)."""
    return _ENABLED_PID.get() == os.getpid()


@contextmanager
def frame_progress(on: bool | None = None) -> Iterator[bool]:
    """Within the block, :func:`frames` shows bars; ``on`` None: only if stderr is a terminal."""
    show = sys.stderr.isatty() if on is None else bool(on)
    token = _ENABLED_PID.set(os.getpid() if show else None)
    try:
        yield show
    finally:
        _ENABLED_PID.reset(token)


@contextmanager
def run_label(label: str) -> Iterator[None]:
    """Label the bars of the runs inside the block (e.g. the variant's name)."""
    token = _LABEL.set(str(label))
    try:
        yield
    finally:
        _LABEL.reset(token)


def frames(items: Iterable[T], total: int | None = None) -> Iterable[T]:
    """``items`` unchanged, through a tqdm bar of ``total`` (default ``len(items)``) frames when
    :func:`enabled`; the bar advances when a frame's iteration ends and closes with the loop."""
    if not enabled():
        return items
    return _with_bar(items, total if total is not None else len(items))  # type: ignore[arg-type]


def _with_bar(items: Iterable[T], total: int) -> Iterator[T]:
    from tqdm.auto import tqdm

    bar = tqdm(total=total, desc=_LABEL.get(), unit="frame", file=sys.stderr, leave=False, dynamic_ncols=True)
    try:
        for x in items:
            yield x
            bar.update(1)
    finally:
        bar.close()
