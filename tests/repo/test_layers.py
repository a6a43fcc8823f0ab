"""The import graph points down: custom_factors <- fejgraph (core, io, viz) <- sims <- realdata <- fejgraph.cli.

``realdata`` sits beside ``sims`` and runs on its estimator back ends, so it may import ``sims``; nothing
below imports a layer above it (lazy imports inside functions included)."""
import ast
from pathlib import Path

import pytest

from tests.helpers import REPO_ROOT as ROOT
RANK = {"custom_factors": 0, "fejgraph": 1, "sims": 2, "realdata": 3, "fejgraph.cli": 4}


def _layer(module: str) -> str | None:
    if module == "fejgraph.cli" or module.startswith("fejgraph.cli."):
        return "fejgraph.cli"
    root = module.split(".")[0]
    return root if root in RANK else None


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


def test_layer_of():
    assert [_layer(m) for m in ("fejgraph.cli.kitti", "fejgraph.client", "realdata.report", "numpy")] == \
        ["fejgraph.cli", "fejgraph", "realdata", None]


@pytest.mark.parametrize("package", ["custom_factors", "fejgraph", "sims", "realdata"])
def test_no_upward_import(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files
    upward = []
    for f in files:
        here = _layer(".".join(f.relative_to(ROOT).with_suffix("").parts))
        for target in _imports(f):
            there = _layer(target)
            if there is not None and RANK[there] > RANK[here]:
                upward.append(f"{f.relative_to(ROOT)} imports {target}")
    assert not upward, "\n".join(upward)
