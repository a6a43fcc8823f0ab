"""Packaged reference data (fejgraph.data) and the commands that default to it."""
import json

import numpy as np
import pytest

from fejgraph import data
from fejgraph.cli.main import main
from fejgraph.io import read_tum
from sims.trajectory import SplineTrajectory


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
    summary = json.loads((out / "summary.json").read_text())
    assert sweep["config"]["trajectory"] == summary["config"]["trajectory"] == "gore"  # the name, not a path
    assert sweep["config"]["montecarlo"]["params"]["study"]["trajectory"] == "gore"     # what resume reads
    assert [r["runs_ok"] for r in summary["rows"]] == [1]
    # the truth of the run is the packaged Gore trajectory at the run's frame times
    with np.load(out / "runs" / "keep-fej-n1-px1" / "run_0.npz") as z:
        R, p = SplineTrajectory.from_tum(data.path("gore")).pose(z["t"])
        assert len(z["t"]) == 21  # 2 s at 10 Hz
        np.testing.assert_allclose(z["T_true"][:, :3, 3], p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(z["T_true"][:, :3, :3], R, rtol=0, atol=1e-12)


def test_euroc_defaults_to_the_packaged_ground_truth(tmp_path, capsys):
    out = tmp_path / "euroc"
    assert main(["euroc", "--duration", "3", "--variants", "eqvio", "--no-figures", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    res = s["results"]["eqvio"]
    gt = read_tum(data.path("euroc-v1_01-gt"))
    assert res["ref_span_s"] == pytest.approx([gt.stamps[0], gt.stamps[-1]], abs=1e-6)  # scored against it
    assert res["n_pairs"] == res["n_poses"] == 60 and res["paired_fraction"] == 1.0   # 20 Hz over 3 s, all paired
