"""Entry point of the ``fejgraph`` command (``pyproject.toml``: ``fejgraph = fejgraph.cli.main:main``).

Exit codes: 0 success; 2 usage or data errors (argparse's own, every
:class:`fejgraph.errors.FejgraphError` and every ``OSError``, printed as one line without a traceback);
130 interrupted (Ctrl-C; finished Monte-Carlo runs stay on disk, continue with ``--resume``).

Long runs show a progress bar per run on stderr (frames, ETA; :mod:`fejgraph.progress`) when
stderr is a terminal (or with ``--progress`` where a command has it). Every command runs
OpenBLAS on one thread unless ``OPENBLAS_NUM_THREADS`` is set (:mod:`fejgraph.blas_threads`);
the Monte-Carlo studies cap their workers at one thread always.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from typing import Sequence

from fejgraph.errors import FejgraphError

#: Subcommand modules, in the order ``fejgraph --help`` lists them. Each has ``register(subparsers)``.
COMMANDS: tuple[str, ...] = (
    "fejgraph.cli.vo",
    "fejgraph.cli.vins",
    "fejgraph.cli.report",
    "fejgraph.cli.nullspace",
    "fejgraph.cli.kitti",
    "fejgraph.cli.euroc",
    "fejgraph.cli.gnss",
    "fejgraph.cli.view",
)


class CliError(FejgraphError):
    """A command cannot do what it was asked (bad option value, missing optional part)."""


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("fejgraph")
    except Exception:  # noqa: BLE001 - not installed as a distribution
        return "unknown"


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line (exit code 2) pointing at ``--help``; the
    subcommands' parsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``fejgraph`` parser with every subcommand of :data:`COMMANDS` registered."""
    parser = _Parser(
        prog="fejgraph",
        description="Consistent sliding-window estimation on GTSAM with First-Estimates Jacobians.",
        epilog="Run 'fejgraph COMMAND --help' for the options of a command.")
    parser.add_argument("--version", action="version", version=f"fejgraph {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the command, return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if "OPENBLAS_NUM_THREADS" not in os.environ:  # the user's explicit setting wins
        from fejgraph.blas_threads import limit_blas_threads

        limit_blas_threads(1)  # small dense solves: BLAS threads only contend (fejgraph.blas_threads)
    with warnings.catch_warnings():  # a warning is one line naming the command, as errors are
        warnings.showwarning = lambda msg, *a, **k: print(f"fejgraph {args.command}: warning: {_one_line(msg)}",
                                                          file=sys.stderr)
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from fejgraph.progress import frame_progress

    try:
        with frame_progress(getattr(args, "progress", None)):  # frame bars: on when stderr is a terminal
            return int(args.func(args) or 0)
    except (FejgraphError, OSError) as exc:  # bad input, or the file system refused (disk full, permissions)
        print(f"fejgraph {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fejgraph {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
