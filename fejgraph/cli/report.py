"""'fejgraph report DIR': regenerate summary.json, tables and figures of a results folder from
its saved runs, without rerunning anything (wraps the experiment's 'write_*_report(DIR)')."""
from __future__ import annotations

import argparse
import importlib
from pathlib import Path

#: experiment name ('config["experiment"]' in 'sweep.json') -> "module:function(out_dir) -> summary".
REPORTERS = {
    "vo-room": "sims.vo_report:write_vo_report",
    "vins-marginalization": "sims.vins_report:write_vins_report",
    "gnss-kitti": "realdata.gnss_report:write_gnss_report",
}
_TABLES = {
    "vo-room": "sims.vo_report:format_table",
    "vins-marginalization": "sims.vins_report:format_table",
    "gnss-kitti": "realdata.gnss_report:format_gnss_table",
}


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("report", help="regenerate tables and figures of a results folder from its saved runs",
                       description=__doc__)
    p.add_argument("dir", metavar="DIR", type=Path, help="results folder written by 'fejgraph vo' (or another study)")
    p.set_defaults(func=run)
    return p


def _load(spec: str):
    module, fn = spec.split(":")
    return getattr(importlib.import_module(module), fn)


def experiment_of(out_dir: Path) -> str:
    """The experiment that wrote 'out_dir' (from 'sweep.json', else 'summary.json'; default 'vo-room').
    A file that cannot be read is skipped here; the report names it."""
    from sims.montecarlo import saved_config

    return saved_config(out_dir, []).get("experiment", "vo-room")


def run(args: argparse.Namespace) -> int:
    from fejgraph.cli.main import CliError

    out_dir: Path = args.dir
    if not out_dir.is_dir():
        raise CliError(f"{out_dir}: no such results folder")
    exp = experiment_of(out_dir)
    if exp not in REPORTERS:
        raise CliError(f"{out_dir}: no report for experiment {exp!r} (known: {', '.join(sorted(REPORTERS))})")
    summary = _load(REPORTERS[exp])(out_dir)
    print(_load(_TABLES[exp])(summary), end="")
    written = sorted(p.name for p in out_dir.iterdir() if p.suffix in (".json", ".md", ".csv", ".png"))
    print(f"\nregenerated in {out_dir}: {', '.join(written)}")
    return 0
