"""fejgraph euroc never scores silently against a part of the estimate: the paired fraction and
both time ranges are reported, a low fraction is warned about, and an implausible ground truth
is refused before anything runs."""
import json

import numpy as np
import pytest

from fejgraph.cli.main import main
from fejgraph.data import path as data_path
from fejgraph.io import Trajectory, read_tum, write_tum
from fejgraph.io.eqvio_csv import read_eqvio_csv

EUROC = ["euroc", "--variants", "eqvio", "--duration", "6", "--no-figures"]


@pytest.fixture(scope="module")
def gt() -> Trajectory:
    return read_tum(data_path("euroc-v1_01-gt"))


@pytest.fixture(scope="module")
def t0() -> float:
    return read_eqvio_csv(max_duration=1.0).t0


def _cut(gt: Trajectory, lo: float, hi: float) -> Trajectory:
    keep = (gt.stamps >= lo) & (gt.stamps <= hi)
    return Trajectory(gt.stamps[keep], gt.positions[keep], gt.quats_xyzw[keep])


def test_a_ground_truth_covering_a_third_is_reported_and_warned_about(gt, t0, tmp_path, capsys):
    p = tmp_path / "gt_third.txt"
    write_tum(p, _cut(gt, t0 - 1.0, t0 + 2.0))
    out = tmp_path / "out"
    assert main([*EUROC, "--gt", str(p), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    warns = [ln for ln in err.splitlines() if "warning" in ln and "eqvio" in ln]
    assert len(warns) == 1 and "paired" in warns[0] and "%" in warns[0], err
    res = json.loads((out / "summary.json").read_text())["results"]["eqvio"]
    assert 0.25 < res["paired_fraction"] < 0.4
    assert res["ref_span_s"][1] == pytest.approx(t0 + 2.0, abs=0.06)
    assert res["est_span_s"][1] - res["est_span_s"][0] == pytest.approx(6.0, abs=0.2)
    assert json.loads((out / "summary.json").read_text())["warnings"] == [warns[0].split("warning: ", 1)[1]]


def test_a_full_ground_truth_reports_full_pairing_without_a_warning(gt, t0, tmp_path, capsys):
    p = tmp_path / "gt.txt"
    write_tum(p, _cut(gt, t0 - 1.0, t0 + 8.0))
    out = tmp_path / "out"
    assert main([*EUROC, "--gt", str(p), "--out", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err
    res = json.loads((out / "summary.json").read_text())["results"]["eqvio"]
    assert res["paired_fraction"] > 0.95 and res["n_pairs"] >= 0.95 * res["n_poses"]


@pytest.mark.parametrize("kind, words", [("spike", "faster than"), ("elsewhere", "covers none")])
def test_an_implausible_or_disjoint_ground_truth_is_refused_before_running(kind, words, gt, t0, tmp_path, capsys):
    g = _cut(gt, t0 - 1.0, t0 + 8.0)
    if kind == "spike":  # a 1e6 m spike: an ATE of kilometres otherwise
        pos = g.positions.copy()
        pos[40] += [1e6, 0, 0]
        g = Trajectory(g.stamps, pos, g.quats_xyzw)
    else:  # an hour later
        g = Trajectory(g.stamps + 3600.0, g.positions, g.quats_xyzw)
    p = tmp_path / "gt_bad.txt"
    write_tum(p, g)
    assert main([*EUROC, "--gt", str(p), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "gt_bad.txt" in err and "Traceback" not in err, err
    if kind == "spike":
        assert "line 42" in err  # header, then pose k on line k + 2
    assert not (tmp_path / "out").exists()


def test_evaluate_trajectory_reports_pairing(gt):
    from realdata.report import evaluate_trajectory

    est = _cut(gt, gt.stamps[0], gt.stamps[0] + 30.0)
    ref = _cut(gt, gt.stamps[0], gt.stamps[0] + 10.0)
    entry, _ = evaluate_trajectory(est, ref, "pos_yaw")
    assert entry["n_pairs"] == len(ref) and entry["paired_fraction"] == pytest.approx(len(ref) / len(est))
    np.testing.assert_allclose(entry["est_span_s"], [est.stamps[0], est.stamps[-1]])
    np.testing.assert_allclose(entry["ref_span_s"], [ref.stamps[0], ref.stamps[-1]])
