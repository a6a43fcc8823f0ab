"""Command line ``fejgraph``: one module per subcommand, each a thin wrapper over a public function.

``fejgraph.cli`` is the one top layer that imports ``sims`` (DESIGN.md, layering). Heavy imports
(gtsam, the simulators, matplotlib) happen inside the commands, so ``fejgraph --help`` is quick.
To add a command, write ``fejgraph/cli/<name>.py`` with ``register(subparsers)`` (which sets
``func=run`` on its parser; ``run(args) -> int``) and list the module in
:data:`fejgraph.cli.main.COMMANDS`.
"""
from fejgraph.cli.main import COMMANDS, CliError, build_parser, main

__all__ = ["COMMANDS", "CliError", "build_parser", "main"]
