"""What a run and a sweep return or raise: a variant's failure, a run that stopped at a frame, the sweep's result."""
from __future__ import annotations

import traceback as tb
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from fejgraph.errors import FejgraphError
from fejgraph.metrics import RunRecord

__all__ = ["RunFailure", "RunAborted", "SweepResult", "SweepError", "ResumeError", "call_variant"]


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


class SweepError(FejgraphError, ValueError):
    """A sweep cannot start as asked (a count out of range, an unusable scheduler, a folder in use)."""


class ResumeError(SweepError):
    """A folder cannot be resumed as asked: nothing to resume, another study's sweep, or other settings."""
