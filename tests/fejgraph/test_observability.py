"""The observability monitor (fejgraph.observability): information along the unobservable directions."""
import warnings

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from fejgraph.engine import Smoother
from fejgraph.observability import (EnginePriors, ObservabilityMonitor, injected_information,
                                    key_kind, marginal_priors, spurious_information)
from fejgraph.variants import Variant


def _chain(seed=0, n=5, prior=False):
    """Pose3 chain with between factors and landmarks seen by two poses (relative measurements only)."""
    rng = np.random.default_rng(seed)
    core = Smoother(Variant.BATCH)
    vals = gtsam.Values()
    poses = [gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.normal(0, 0.3, 3)), rng.normal(0, 2, 3)) for _ in range(n)]
    for i, p in enumerate(poses):
        vals.insert(X(i), p)
    pts = rng.normal(0, 5, (n, 3))
    for j, p in enumerate(pts):
        vals.insert(L(j), gtsam.Point3(*p))
    core.insert(vals)
    noise6, noise3 = gtsam.noiseModel.Isotropic.Sigma(6, 0.1), gtsam.noiseModel.Isotropic.Sigma(3, 0.2)
    fs = [gtsam.BetweenFactorPose3(X(i), X(i + 1), poses[i].between(poses[i + 1]), noise6) for i in range(n - 1)]
    for j in range(n):
        for i in (j, (j + 1) % n):
            fs.append(gtsam.BearingRangeFactor3D(X(i), L(j), poses[i].bearing(pts[j]), poses[i].range(pts[j]),
                                                   gtsam.noiseModel.Isotropic.Sigma(3, 0.05)))
    if prior:
        fs.append(gtsam.PriorFactorPose3(X(0), poses[0], noise6))
    core.add_factors(fs)
    return core


def test_relative_window_has_no_information_along_the_nullspace():
    r = spurious_information(_chain(), prior_slots=())["window"]
    assert r.total < 1e-12
    assert set(r.groups) == {"translation", "rotation"}
    assert all(v < 1e-12 for v in r.groups.values())
    assert r.dims == 5 * 6 + 5 * 3


def test_an_absolute_factor_shows_as_information_along_the_nullspace():
    r = spurious_information(_chain(prior=True), prior_slots=())["window"]
    assert r.total > 1e-3
    assert r.groups["translation"] > 1e-3 and r.groups["rotation"] > 1e-3


def _vo_run(variant, seconds=7.0, window=8, has_first_estimate=None):
    from sims.vo_room import VoRoomConfig, build_vo_room
    from fejgraph.backends.vo import SmootherVoBackend
    from sims.vo_run import run_vo

    ds = build_vo_room(VoRoomConfig(camera="stereo", duration_s=seconds, window=window), 0, 1)
    b = SmootherVoBackend(variant, ds.camera_model, False, window)
    if has_first_estimate is not None:
        b.core.has_first_estimate = has_first_estimate
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = run_vo(ds, b)
    return b.monitor, rec, caught


@pytest.fixture(scope="module")
def vo_runs():
    return {v: _vo_run(v) for v in (Variant.FEJ, Variant.STANDARD)}


def test_fej_injects_nothing_and_standard_does(vo_runs):
    fej, rec_fej, warn_fej = vo_runs[Variant.FEJ]
    std, rec_std, warn_std = vo_runs[Variant.STANDARD]
    x_fej, x_std = fej.series(), std.series()
    assert len(x_fej) == len(x_std) > 10                       # one record per marginalization
    assert np.isnan(x_fej[0]) and np.isnan(x_std[0])           # no prior before the first one
    assert np.nanmax(np.abs(x_fej)) <= 1e-12
    assert np.nanmax(x_std) > 1e-6
    assert not [w for w in warn_fej if "observability monitor" in str(w.message)]
    assert len([w for w in warn_std if "observability monitor" in str(w.message)]) == 1   # warned once
    np.testing.assert_array_equal(rec_std.extras["spurious_information"], x_std)          # in the run record


def test_fej_without_first_estimates_on_landmarks_is_caught():
    """The check can fail: FEJ whose landmarks get no first estimate relinearizes the prior's landmarks
    (VO's KEEP prior holds the landmarks of the marginalized pose: poses share no factor)."""
    from fejgraph.engine.value_types import default_has_first_estimate

    mon, _, caught = _vo_run(Variant.FEJ, has_first_estimate=lambda k, t: gtsam.Symbol(k).chr() != ord("l") and
                             default_has_first_estimate(k, t))
    assert np.nanmax(mon.series()) > 1e-6
    assert [w for w in caught if "observability monitor" in str(w.message)]


def test_injected_information_is_nan_without_priors():
    core = _chain()
    assert np.isnan(injected_information(EnginePriors(core)))
    assert isinstance(marginal_priors(core), EnginePriors)


def test_drop_in_takes_a_monitor_and_lock_variants_refuse_it():
    from fejgraph import FixedLagSmoother
    from fejgraph.errors import ConfigError

    mon = ObservabilityMonitor()
    s = FixedLagSmoother(2.0, monitor=mon)
    assert s.monitor is mon
    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.1)
    for k in range(6):
        f = gtsam.NonlinearFactorGraph()
        v = gtsam.Values()
        p = gtsam.Pose3(gtsam.Rot3.Rz(0.1 * k), np.array([k, 0.2 * k * k, 0.0]))
        v.insert(X(k), p)
        if k == 0:
            f.add(gtsam.PriorFactorPose3(X(0), p, noise))
        else:
            f.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(gtsam.Rot3.Rz(0.1), np.array([1.0, 0.3, 0])),
                                           noise))
        s.update(f, v, {X(k): float(k)})
    assert len(mon.injected) >= 2
    assert np.nanmax(np.abs(mon.series())) <= 1e-12          # FEJ
    with pytest.raises(ConfigError, match="monitor"):
        FixedLagSmoother(2.0, variant="lock-batch", monitor=ObservabilityMonitor())


def test_study_back_end_monitor_records_zero_for_fej_only():
    """The VO study's back end records, per marginalization, 0 for FEJ and > 1e-6 for STANDARD."""
    from sims.vo_room import VoRoomConfig, build_vo_room
    from fejgraph.backends.vo import SmootherVoBackend
    from sims.vo_run import run_vo

    ds = build_vo_room(VoRoomConfig(camera="stereo", duration_s=7.0, window=8), 0, 1)
    out = {}
    for v in (Variant.FEJ, Variant.STANDARD):
        b = SmootherVoBackend(v, ds.camera_model, False, 8)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            rec = run_vo(ds, b)
        out[v] = b.monitor.series()
        assert isinstance(b.monitor.source, EnginePriors) and b.monitor.source.core is b.smoother
        np.testing.assert_array_equal(rec.extras["spurious_information"], out[v])
    assert len(out[Variant.FEJ]) > 10 and np.isnan(out[Variant.FEJ][0])
    assert np.nanmax(np.abs(out[Variant.FEJ])) <= 1e-12
    assert np.nanmax(out[Variant.STANDARD]) > 1e-6


def test_key_kind_reads_gtsam_types_and_state_kinds():
    from gtsam.symbol_shorthand import B, V

    assert key_kind(X(0), "Pose3", 6) == "pose"
    assert key_kind(B(0), "ConstantBias", 6) == key_kind(B(0), "Bias", 6) == "bias"   # GTSAM type, state kind
    assert key_kind(V(0), "Vector", 3) == "velocity" and key_kind(B(0), "Vector", 3) == "bias"
    assert key_kind(L(0), "Point3", 3) == "point"
    assert key_kind(V(0), "Vector", 9) is None and key_kind(L(0), "Cal3_S2", 5) is None
