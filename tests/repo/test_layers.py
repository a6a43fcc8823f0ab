"""The import graph points down: custom_factors <- fejgraph (core, io, viz) <- fejgraph.backends <- sims, realdata
<- fejgraph.cli.

``sims`` and ``realdata`` sit side by side on the back ends of ``fejgraph.backends``: neither imports the other,
and nothing below imports a layer above it (lazy imports inside functions included)."""
import ast
from pathlib import Path

import pytest

from tests.helpers import REPO_ROOT as ROOT
RANK = {"custom_factors": 0, "fejgraph": 1, "fejgraph.backends": 2, "sims": 3, "realdata": 3, "fejgraph.cli": 4}


def _layer(module: str) -> str | None:
    for sub in ("fejgraph.cli", "fejgraph.backends"):
        if module == sub or module.startswith(sub + "."):
            return sub
    root = module.split(".")[0]
    return root if root in RANK else None


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


def test_layer_of():
    assert [_layer(m) for m in ("fejgraph.cli.kitti", "fejgraph.client", "fejgraph.backends.vo", "realdata.report",
                                "numpy")] == ["fejgraph.cli", "fejgraph", "fejgraph.backends", "realdata", None]


@pytest.mark.parametrize("package", ["custom_factors", "fejgraph", "sims", "realdata"])
def test_no_upward_or_sideways_import(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files
    wrong = []
    for f in files:
        here = _layer(".".join(f.relative_to(ROOT).with_suffix("").parts))
        for target in _imports(f):
            there = _layer(target)
            if there is not None and there != here and RANK[there] >= RANK[here]:
                wrong.append(f"{f.relative_to(ROOT)} imports {target}")
    assert not wrong, "\n".join(wrong)
