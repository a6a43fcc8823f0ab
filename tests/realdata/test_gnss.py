"""GNSS/INS on KITTI's IMU and GPS: outage bookkeeping, NIS, the run and its results folder."""
import json

import gtsam
import numpy as np
import pytest

from fejgraph import FixedLagSmoother
from fejgraph.cli.main import main
from fejgraph.errors import ConfigError
from realdata.gnss_holdout import (Outage, nis_position, nis_summary, outage_end_errors, plan_outages,
                                            position_covariance_world, withheld_mask)
from realdata.gnss_kitti import GnssConfig, gnss_outages, load_kitti_gnss, run_gnss_variant
from realdata.gnss_report import build_summary, load_run, save_run

SHORT = GnssConfig(max_epochs=45, n_outages=1, outage_s=8.0)


@pytest.fixture(scope="module")
def data():
    return load_kitti_gnss()


def test_plan_outages_spread_and_refused():
    o = plan_outages(10.0, 110.0, 3, 10.0)
    assert [(x.start_s, x.end_s) for x in o] == [(30.0, 40.0), (55.0, 65.0), (80.0, 90.0)]
    assert plan_outages(0.0, 100.0, 0, 30.0) == []
    with pytest.raises(ConfigError, match="do not fit"):
        plan_outages(0.0, 100.0, 3, 25.0)
    t = np.array([29.9, 30.0, 39.99, 40.0, 60.0])
    assert withheld_mask(t, o).tolist() == [False, True, True, False, True]


def test_nis_hand_computed():
    R = gtsam.Rot3.Rz(np.pi / 2).matrix()            # body x -> world y
    P = np.zeros((6, 6))
    P[:3, :3] = np.eye(3) * 7.0                        # rotation block: not used
    P[3:, 3:] = np.diag([1.0, 4.0, 9.0])               # body-frame translation block
    np.testing.assert_allclose(position_covariance_world(R, P), np.diag([4.0, 1.0, 9.0]), atol=1e-12)
    # S = diag(4, 1, 9) + I = diag(5, 2, 10); e = (2, 1, 3): 4/5 + 1/2 + 9/10 = 2.2
    assert nis_position([2.0, 1.0, 3.0], [0.0, 0.0, 0.0], R, P, np.eye(3)) == pytest.approx(2.2, abs=1e-12)
    # without the rotation the body block would give 4/2 + 1/5 + 9/10 = 3.1: the chart matters
    assert nis_position([2.0, 1.0, 3.0], np.zeros(3), np.eye(3), P, np.eye(3)) == pytest.approx(3.1, abs=1e-12)


def test_nis_summary_band_and_outage_ends():
    s = nis_summary([1.0, 2.0, 6.0, np.nan])
    assert s["n"] == 3 and s["mean"] == pytest.approx(3.0) and s["inside"]
    from scipy.stats import chi2
    assert s["band_95"][0] == pytest.approx(chi2.ppf(0.025, 9) / 3)
    t = np.arange(10.0)
    o = [Outage(2.0, 5.0), Outage(7.0, 7.5)]
    held = withheld_mask(t, o)
    e = outage_end_errors(t, t * 10.0, held, o)
    assert e[0]["n_withheld"] == 3 and e[0]["t_end_s"] == 4.0 and e[0]["end_error_m"] == 40.0
    assert e[1]["n_withheld"] == 1 and e[1]["end_error_m"] == 70.0 and e[1]["reached_end"]
    stopped = outage_end_errors(t[:4], t[:4] * 10.0, held[:4], o)   # the run stopped inside the first outage
    assert not stopped[0]["reached_end"] and stopped[0]["end_error_m"] is None and stopped[0]["last_error_m"] == 30.0


class _Spy(FixedLagSmoother):
    """Records the GPS measurements that reach the smoother."""

    seen: list

    def update(self, newFactors=None, newTheta=None, timestamps=None, factorsToRemove=()):
        for i in range(newFactors.size()):
            f = newFactors.at(i)
            if isinstance(f, gtsam.GPSFactor):
                self.seen.append((int(f.keys()[0]), np.asarray(f.measurementIn(), float)))
        return super().update(newFactors, newTheta, timestamps, factorsToRemove)


def test_withheld_fixes_never_reach_the_smoother(data):
    spy = {}

    def make(variant, lag):
        s = _Spy(lag, variant=variant)
        s.seen = []
        spy["s"] = s
        return s

    run = run_gnss_variant(data, "fej", SHORT, make_smoother=make)
    assert run.completed and run.withheld.sum() in (8, 9)  # fixes come every 0.9999 s
    seen_keys = {k for k, _ in spy["s"].seen}
    withheld_keys = {gtsam.symbol("x", int(i)) for i in run.epoch[run.withheld]}
    used_keys = {gtsam.symbol("x", int(i)) for i in run.epoch[run.used]}
    assert seen_keys.isdisjoint(withheld_keys)
    assert used_keys <= seen_keys
    held_fixes = data.gps_p[run.epoch[run.withheld]]
    for _, z in spy["s"].seen:                     # no withheld measurement under another key either
        assert np.min(np.linalg.norm(held_fixes - z, axis=1)) > 1e-9
    t0, (o,) = gnss_outages(data, SHORT)
    assert np.all(o.contains(run.t) == run.withheld)


def test_run_and_reload(data, tmp_path):
    run = run_gnss_variant(data, "lock-batch", SHORT)
    assert run.completed and run.t.size == 45 - 1 - SHORT.init_epochs + 1
    # outside the outage the latest position sits on the fix within a few GPS sigmas
    assert np.median(run.err_m[run.used]) < 3 * SHORT.gps_sigma_m
    assert np.all(np.isfinite(run.nis[run.withheld]))
    back = load_run(save_run(tmp_path, run))
    assert back.status == run.status and np.array_equal(back.p, run.p) and np.array_equal(back.withheld, run.withheld)
    s = build_summary({"lock-batch": back}, [Outage(*x) for x in [(0, 1)]], SHORT.to_dict())
    assert s["variants"]["lock-batch"]["speed"]["median_over_bfls"] == pytest.approx(1.0)


def test_failure_is_recorded_not_raised(data):
    def make(variant, lag):
        class Broken(FixedLagSmoother):
            def update(self, *a, **k):
                raise RuntimeError("indeterminant system near x21")
        return Broken(lag, variant=variant)

    run = run_gnss_variant(data, "fej", SHORT, make_smoother=make)
    assert not run.completed and run.status.startswith("failed at update 0 (epoch 21, x21): RuntimeError")
    assert run.t.size == 0


def test_cli_and_report(tmp_path, capsys):
    out = tmp_path / "gnss"
    assert main(["gnss", "--max-epochs", "40", "--outages", "1", "--outage-s", "6", "--variants", "fej,lock-batch",
                 "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["config"]["experiment"] == "gnss-kitti" and list(s["variants"]) == ["fej", "lock-batch"]
    assert s["variants"]["fej"]["nis_withheld"]["n"] in (6, 7)
    written = {name: (out / name).read_bytes() for name in ("summary.md", "trajectory.png", "errors.png", "nis.png")}
    for name in written:
        (out / name).unlink()
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    assert "fej" in capsys.readouterr().out
    s2 = json.loads((out / "summary.json").read_text())
    assert s2["variants"] == s["variants"]
    for name, data in written.items():  # the same table and figures, byte for byte
        assert (out / name).read_bytes() == data, name


def test_cli_refuses_bad_input(tmp_path, capsys):
    assert main(["gnss", "--variants", "fej,nope", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "unknown variant 'nope'" in err and err.count("\n") == 1
    assert main(["gnss", "--outages", "9", "--outage-s", "60", "--out", str(tmp_path / "y")]) == 2
    assert "do not fit" in capsys.readouterr().err
