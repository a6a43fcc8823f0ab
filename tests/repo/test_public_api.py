"""The public surface: every name in a package's ``__all__`` resolves to the object of the module that
defines it, ``sims`` and ``realdata`` resolve their names lazily (a small module does not import the studies), and the
Python examples of the README and the guides import only those public names."""
import importlib
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import REPO_ROOT as ROOT
PACKAGES = ["fejgraph", "fejgraph.frontend", "fejgraph.backends", "fejgraph.nullspace", "fejgraph.viz",
            "fejgraph.viz.viewer", "custom_factors", "sims", "sims.montecarlo", "realdata"]
ROOTS = ("fejgraph", "custom_factors", "sims", "realdata")


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_resolves_to_its_defining_object(package):
    mod = importlib.import_module(package)
    assert mod.__all__ and len(set(mod.__all__)) == len(mod.__all__)
    for name in mod.__all__:
        obj = getattr(mod, name)
        home = getattr(obj, "__module__", None)
        if home and home != package and home.split(".")[0] in ROOTS:
            assert getattr(importlib.import_module(home), name) is obj, (package, name, home)
    assert set(mod.__all__) <= set(dir(mod))


def test_sims_and_realdata_names_resolve_lazily():
    code = ("import sys, sims.trajectory, sims; assert 'sims.vo_experiment' not in sys.modules; "
            "f = sims.run_vo_study; assert 'sims.vo_experiment' in sys.modules and f is sims.run_vo_study")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    code = ("import sys, realdata.euroc_nees, realdata; assert 'realdata.kitti_run' not in sys.modules; "
            "assert 'sims' not in sys.modules; f = realdata.run_kitti; assert f.__module__ == 'realdata.kitti_run'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    import sims

    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        sims.not_a_name


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


DOCS = [ROOT / "README.md", ROOT / "docs" / "getting-started.md", *sorted((ROOT / "docs" / "guide").glob("*.md"))]


@pytest.mark.parametrize("path", DOCS, ids=[p.name for p in DOCS])
def test_examples_import_only_public_names(path):
    """``from P import a, b`` in an example: ``P`` is a package (or GTSAM/numpy) and every name is in its ``__all__``."""
    for block in _python_blocks(path):
        for pkg, names in re.findall(r"^from ([\w.]+) import ([^\n]+)$", block, flags=re.M):
            root = pkg.split(".")[0]
            if root not in ROOTS:
                continue
            assert pkg in PACKAGES, f"{path.name}: deep import from {pkg}"
            public = importlib.import_module(pkg).__all__
            for name in (n.strip() for n in names.split("#")[0].split(",")):
                sub = importlib.util.find_spec(f"{pkg}.{name}") if name not in public else None
                assert name in public or (sub is not None and sub.submodule_search_locations), \
                    f"{path.name}: {pkg}.{name} is neither public nor a subpackage"
        for mod in re.findall(r"^import ([\w.]+)", block, flags=re.M):
            assert mod.split(".")[0] not in ROOTS or mod in PACKAGES, mod
