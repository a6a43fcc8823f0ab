"""'fejgraph nullspace --problem P [--json]': the nullspace dimension of each estimator's information
matrix on a small instance (wraps fejgraph.nullspace.nullspace_summary).

JSON layout: '{"batch": d, "standard": d, "fej": d, ..., "world": {...}}', GTSAM's own Pose3
chart at the top level, the paper's chart (position perturbed in the world frame) under '"world"'.
"""
from __future__ import annotations

import argparse
import json

PROBLEMS = ("vo-stereo", "vo-mono", "vins")


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("nullspace", help="nullspace dimensions of BATCH / STANDARD / FEJ information matrices",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--problem", choices=PROBLEMS, default="vo-stereo", help="which small instance (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)
    return p


def format_summary(result: dict) -> str:
    """Human-readable listing: the nullspace dimension of each estimator in GTSAM's chart and in the
    world chart side by side (entries that are not counts, such as ``"details"``, are summarized)."""
    world = result.get("world") if isinstance(result.get("world"), dict) else {}
    names = [k for k, v in result.items() if k != "world" and isinstance(v, int)]
    width = max([len("estimator")] + [len(k) for k in names])
    lines = [f"{'estimator'.ljust(width)}  GTSAM chart  world chart"]
    for k in names:
        lines.append(f"{k.ljust(width)}  {str(result[k]).rjust(11)}  {str(world.get(k, '')).rjust(11)}")
    d = result.get("details")
    if isinstance(d, dict):
        facts = [f"{k} {d[k]}" for k in ("problem", "n_states", "dim", "n_marginalized") if k in d]
        if "directions" in d:
            facts.append("analytic directions " + ", ".join(map(str, d["directions"])))
        lines += ["", "; ".join(facts) + " (details: --json)"]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    from fejgraph.cli.main import CliError

    try:
        from fejgraph.nullspace import nullspace_summary
    except ImportError as exc:
        raise CliError(f"the nullspace diagnostics (fejgraph.nullspace) are not available: {exc}") from None
    result = nullspace_summary(args.problem)
    if args.json:
        from fejgraph.io.results import jsonable

        print(json.dumps(jsonable(result), indent=2, allow_nan=False))
    else:
        print(format_summary(result), end="")
    return 0
