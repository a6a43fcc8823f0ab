"""Packaged reference data (fejgraph.data) and the commands that default to it."""
import json

import pytest

from fejgraph import data
from fejgraph.cli.main import main
from fejgraph.io import read_tum


def test_every_packaged_file_is_installed_and_documented():
    table = (data.path("gore").parent / "README.md").read_text()
    for name, fname in data.FILES.items():
        p = data.path(name)
        assert p.name == fname and p.stat().st_size > 100_000
        assert f"`{name}`" in table and f"`{fname}`" in table  # provenance + licence row
    assert len(read_tum(data.path("gore"))) == 3445
    assert len(read_tum(data.path("euroc-v1_01-gt"))) == 2895


def test_resolve_maps_names_and_keeps_paths(tmp_path):
    assert data.resolve("gore") == data.path("gore")
    assert data.resolve(tmp_path / "x.txt") == tmp_path / "x.txt"
    assert data.resolve("builtin.txt").name == "builtin.txt"
    with pytest.raises(KeyError, match="known: gore"):
        data.path("nope")


def test_vins_runs_on_the_packaged_gore_and_records_its_name(tmp_path, capsys):
    out = tmp_path / "vins"
    assert main(["vins", "--trajectory", "gore", "--duration", "2", "--runs", "1", "--policies", "keep",
                 "--fej", "on", "--clones", "1", "--references", "none", "--out", str(out), "--no-progress"]) == 0
    sweep = json.loads((out / "sweep.json").read_text())
    assert "gore" in json.dumps(sweep) and "shared" not in json.dumps(sweep)
    rows = json.loads((out / "summary.json").read_text())["rows"]
    assert [r["runs_ok"] for r in rows] == [1]


def test_euroc_defaults_to_the_packaged_ground_truth(tmp_path, capsys):
    out = tmp_path / "euroc"
    assert main(["euroc", "--duration", "3", "--variants", "eqvio", "--no-figures", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["results"]["eqvio"]["n_pairs"] > 40  # 20 Hz ground truth over 3 s
