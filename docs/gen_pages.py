"""Pages made at build time (mkdocs-gen-files): the command-line reference from the argparse
parsers of ``fejgraph.cli`` and the notebooks from ``notebooks/`` (rendered as saved, not run)."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import mkdocs_gen_files

ROOT = Path(__file__).resolve().parents[1]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:  # argparse keeps the subcommands here
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def cli_reference() -> str:
    from fejgraph.cli.main import build_parser

    os.environ["COLUMNS"] = "100"  # argparse wraps help at the terminal width: fix it
    parser = build_parser()
    out = ["# Command line", "",
           "Generated from the argument parsers of `fejgraph.cli` when the site is built, so it is the "
           "`--help` of the installed version. Errors print one line and exit with code 2; Ctrl-C "
           "exits with 130. What each study writes: [The studies and their outputs](guide/studies.md).", "",
           "```text", parser.format_help().rstrip(), "```", ""]
    for name, sub in _subparsers(parser).items():
        out += [f"## `fejgraph {name}`", "", "```text", sub.format_help().rstrip(), "```", ""]
    return "\n".join(out)


with mkdocs_gen_files.open("cli.md", "w") as f:
    f.write(cli_reference())

for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
    with mkdocs_gen_files.open(f"notebooks/{nb.name}", "w") as f:
        f.write(nb.read_text())
