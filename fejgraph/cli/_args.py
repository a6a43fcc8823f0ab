"""Argument types and option groups shared by the ``fejgraph`` subcommands."""
from __future__ import annotations

import argparse
from pathlib import Path


def positive_int(s: str) -> int:
    """An integer >= 1 (argparse ``type=``)."""
    v = int(s)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def non_negative_int(s: str) -> int:
    """An integer >= 0 (argparse ``type=``; seeds)."""
    v = int(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def positive_float(s: str) -> float:
    """A finite float > 0 (argparse ``type=``)."""
    v = float(s)
    if not 0 < v < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {v}")
    return v


def finite_float(s: str) -> float:
    """A finite float (argparse ``type=``)."""
    v = float(s)
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {v}")
    return v


def check_save(args: argparse.Namespace) -> None:
    """Before anything runs: ``--save FILE.rrd``, if given, must be a writable file path."""
    if getattr(args, "save", None) is not None:
        from fejgraph.io.results import check_output_file

        check_output_file(args.save, "--save")


def add_overwrite_progress(p: argparse.ArgumentParser) -> None:
    """``--overwrite`` and ``--[no-]progress`` of a Monte-Carlo sweep."""
    p.add_argument("--overwrite", action="store_true", help="delete the runs already in --out first")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: on if stderr is a terminal)")


def add_live_viewer(p: argparse.ArgumentParser) -> None:
    """``--rerun`` and ``--save FILE.rrd``: re-run run 0 live in the rerun viewer (extra 'viz')."""
    p.add_argument("--rerun", action="store_true",
                   help="first re-run run 0 of every variant in this process, streaming it live to the rerun "
                        "viewer (window, first estimates, marginalized states, covariances, NEES; extra 'viz')")
    p.add_argument("--save", type=Path, metavar="FILE.rrd",
                   help="write that live recording to FILE.rrd instead of opening a viewer (implies --rerun)")


def refuse_changed_settings(given: dict, saved: dict, options: dict, out_dir: Path) -> None:
    """On ``--resume``: refuse (exit 2) every setting given on the command line whose value differs
    from the one in ``out_dir/sweep.json``. ``given``/``saved``: ``{setting: value}`` (a setting
    missing from ``saved`` had its default there); ``options``: ``{setting: option name}``."""
    from sims.montecarlo import ResumeError

    norm = lambda v: list(v) if isinstance(v, (list, tuple)) else v  # noqa: E731 - JSON keeps lists
    diffs = [f"{options[k]} {given[k]!r} (the sweep there has {saved.get(k, 'the default')!r})"
             for k in options if given.get(k) is not None and norm(given[k]) != norm(saved.get(k))]
    if diffs:
        raise ResumeError(f"--resume {out_dir}: {'; '.join(diffs)} differ from its {out_dir / 'sweep.json'}; "
                          "leave them out to resume with the sweep's settings, or start a new --out")
