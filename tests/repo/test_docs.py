"""The documentation site's sources are complete (the strict build itself runs in .ci/run)."""
import io
import runpy
import sys
import types

from tests.helpers import REPO_ROOT as ROOT


def _generated_pages(monkeypatch) -> dict[str, str]:
    """Run docs/gen_pages.py as mkdocs-gen-files would, collecting what it writes."""
    out: dict[str, str] = {}

    class _File(io.StringIO):
        def __init__(self, name):
            super().__init__()
            self.name = name

        def __exit__(self, *exc):
            out[self.name] = self.getvalue()
            return super().__exit__(*exc)

    fake = types.ModuleType("mkdocs_gen_files")
    fake.open = lambda name, mode="r": _File(name)
    monkeypatch.setitem(sys.modules, "mkdocs_gen_files", fake)
    monkeypatch.setenv("COLUMNS", "100")  # the script sets it; monkeypatch restores the caller's value
    runpy.run_path(str(ROOT / "docs" / "gen_pages.py"))
    return out


def test_cli_reference_has_every_command_and_notebooks_are_copied(monkeypatch):
    from fejgraph.cli.main import COMMANDS

    pages = _generated_pages(monkeypatch)
    cli = pages["cli.md"]
    for mod in COMMANDS:
        name = mod.rsplit(".", 1)[1]
        assert f"## `fejgraph {name}`" in cli and f"usage: fejgraph {name}" in cli, name
    assert "--trajectory {builtin,gore,PATH}" in cli
    notebooks = sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb"))
    assert sorted(k.split("/", 1)[1] for k in pages if k.startswith("notebooks/")) == notebooks


def test_every_nav_page_exists_and_every_notebook_is_in_the_nav():
    import re

    nav = (ROOT / "mkdocs.yml").read_text()
    pages = re.findall(r":\s+([\w/.-]+\.(?:md|ipynb))\s*$", nav, re.M)
    generated = {"cli.md"} | {f"notebooks/{p.name}" for p in (ROOT / "notebooks").glob("*.ipynb")}
    for page in pages:
        assert page in generated or (ROOT / "docs" / page).is_file(), page
    for nb in (ROOT / "notebooks").glob("*.ipynb"):
        assert f"notebooks/{nb.name}" in pages, nb.name
