"""Execute every notebook in notebooks/ on small settings, raising on the first failing cell.

A notebook opens with a parameter cell: a code cell tagged ``parameters`` holding
``NAME = value`` lines (its defaults run in a few minutes at most). The test injects a cell
right after it, papermill style, that overrides those names with the small settings of
:data:`SMALL` (or of the notebook's own metadata ``{"fejgraph": {"test_parameters": {...}}}``),
and runs the notebook with nbclient in a temporary working directory, so relative output
folders (``OUT = "results/..."``) land there. A notebook with a parameter cell but no small
settings fails the test: give it some before committing it. Notebooks in git keep no outputs.
"""
from __future__ import annotations

import os
from pathlib import Path

import nbclient
import nbformat
import pytest

from tests.helpers import REPO_ROOT

NOTEBOOKS = REPO_ROOT / "notebooks"
TIMEOUT_S = 240  # per cell

#: Small settings per notebook (seconds each on two shared cores).
SMALL: dict[str, dict] = {
    "vo_consistency.ipynb": {"RUNS": 1, "DURATION_S": 2.0, "VARIANTS": "fej,standard", "WINDOW": 5, "WORKERS": 1},
    "nullspace.ipynb": {"PROBLEMS": ["vo-stereo", "vins"], "N_SMALLEST": 10},
    "rerun_viewer.ipynb": {"DURATION_S": 2.0, "WINDOW": 4, "VARIANTS": ["fej", "standard"], "SHOW": False},
    "vins_policies.ipynb": {"POLICIES": ["keep", "cklam"], "CLONES": [1], "DURATION_S": 2.0, "REFERENCES": [],
                            "RUNS": 1, "WORKERS": 1},
    "euroc_real_data.ipynb": {"VARIANTS": ["fej", "eqvio"], "POLICIES": ["keep"], "DURATION_S": 7.0},
}


def _notebooks() -> list[Path]:
    return sorted(NOTEBOOKS.glob("*.ipynb"))


def _parameter_cell(nb) -> int | None:
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code" and "parameters" in cell.get("metadata", {}).get("tags", []):
            return i
    return None


def _small_settings(path: Path, nb) -> dict | None:
    return SMALL.get(path.name, nb.metadata.get("fejgraph", {}).get("test_parameters"))


def with_parameters(nb, overrides: dict):
    """A copy of ``nb`` with a cell assigning ``overrides`` after its parameter cell."""
    nb = nbformat.from_dict(nb)
    i = _parameter_cell(nb)
    unknown = [k for k in overrides if f"{k} =" not in nb.cells[i].source and f"{k}=" not in nb.cells[i].source]
    assert not unknown, f"overrides {unknown} are not parameters of this notebook"
    src = "# injected by tests/repo/test_notebooks.py\n" + "".join(f"{k} = {v!r}\n" for k, v in overrides.items())
    cell = nbformat.v4.new_code_cell(src, metadata={"tags": ["injected-parameters"]})
    cell["id"] = "injected-parameters"
    nb.cells.insert(i + 1, cell)
    return nb


def test_there_are_notebooks():
    names = {p.name for p in _notebooks()}
    assert {"vo_consistency.ipynb", "nullspace.ipynb", "rerun_viewer.ipynb"} <= names


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.stem)
def test_notebook_is_stripped_and_opens_with_parameters(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None, f"{path.name}: outputs not stripped"
    i = _parameter_cell(nb)
    if path.name in SMALL:
        assert i is not None, f"{path.name}: no code cell tagged 'parameters'"
        assert all(c.cell_type == "markdown" for c in nb.cells[:i]), f"{path.name}: code before the parameter cell"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    if _parameter_cell(nb) is not None:
        small = _small_settings(path, nb)
        assert small is not None, (f"{path.name} has a parameter cell but no small test settings: add them to "
                                   "SMALL in tests/repo/test_notebooks.py or to its metadata fejgraph.test_parameters")
        nb = with_parameters(nb, small)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    client = nbclient.NotebookClient(nb, timeout=TIMEOUT_S, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError naming the cell on the first error
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
