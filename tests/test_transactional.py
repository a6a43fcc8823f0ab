"""Transactional updates: a failing optimize / marginalize / whole update raises a typed
error naming the under-constrained keys and leaves the smoother exactly as before the call, key for key:
values, first estimates, frozen set, kernel factors, native factors, priors and marginalized keys."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from custom_factors.kernels import MonoProjection, RelativePose
from fejgraph.errors import UnderconstrainedError
from fejgraph.policies import Policy, keep_marginalize, marginalize_clones
from fejgraph.variants import Variant
from test_smoother import build, stereo_problem


def full_state(sm) -> dict:
    """Everything an update may change, as plain copies (compared exactly, not approximately)."""
    st = sm.state
    return {
        "keys": sorted(st.keys()),
        "values": {k: st.value(k) for k in st.keys()},
        "first_estimates": {k: st.first_estimate(k) for k in st.keys()},
        "frozen": set(st.frozen),
        "marginalized": set(sm.marginalized),
        "groups": {str(gid): (id(g.kernel), g.keys.copy(), {m: v.copy() for m, v in g.meas.items()},
                              g.sqrt_info.copy(), g.robust) for gid, g in sm.groups.items()},
        "native": [(id(f), tuple(k)) for f, k in sm.native],
        "priors": [(p.keys, p.A.copy(), p.b.copy(), {k: v.copy() for k, v in p.lin_point.items()}) for p in sm.priors],
    }


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        x, y = a[name], b[name]
        if name in ("values", "first_estimates"):
            assert x.keys() == y.keys(), name
            for k in x:
                if x[k] is None or y[k] is None:
                    assert x[k] is None and y[k] is None, (name, gtsam.DefaultKeyFormatter(k))
                else:
                    np.testing.assert_array_equal(x[k], y[k], err_msg=f"{name} {gtsam.DefaultKeyFormatter(k)}")
        elif name == "groups":
            assert x.keys() == y.keys()
            for gid in x:
                (kx, Kx, Mx, Wx, Rx), (ky, Ky, My, Wy, Ry) = x[gid], y[gid]
                assert kx == ky and Rx == Ry and Mx.keys() == My.keys()
                np.testing.assert_array_equal(Kx, Ky)
                np.testing.assert_array_equal(Wx, Wy)
                for m in Mx:
                    np.testing.assert_array_equal(Mx[m], My[m])
        elif name == "priors":
            assert len(x) == len(y)
            for (kx, Ax, bx, lx), (ky, Ay, by, ly) in zip(x, y):
                assert kx == ky and lx.keys() == ly.keys()
                np.testing.assert_array_equal(Ax, Ay)
                np.testing.assert_array_equal(bx, by)
                for k in lx:
                    np.testing.assert_array_equal(lx[k], ly[k])
        else:
            assert x == y, name


def windowed_smoother():
    """A FEJ smoother after one marginalization: it has first estimates, a prior and a marginalized key."""
    poses, pts, obs, kern = stereo_problem(n_poses=6, n_points=40)
    sm = build(Variant.FEJ, poses, pts, obs, kern)
    sm.optimize()
    keep_marginalize(sm, [X(0)])
    sm.optimize()
    assert sm.priors and any(sm.state.first_estimate(k) is not None for k in sm.keys()) and sm.marginalized
    return sm, poses, pts


def add_weak_landmark(sm, pts, key=L(99)):
    """A landmark seen once by a monocular factor from x1: its position is under-constrained (rank 2 of 3)."""
    sm.insert(key, pts[3] + np.array([0.05, 0.0, 0.0]))
    sm.add_factors(MonoProjection(), [[X(1), key]], {"z": np.array([[0.1, 0.05]])}, 1e-3)


def test_failing_marginalize_names_keys_and_changes_nothing():
    sm, poses, pts = windowed_smoother()
    add_weak_landmark(sm, pts)
    sm.optimize()
    before = full_state(sm)
    with pytest.raises(UnderconstrainedError) as e:
        sm.marginalize([X(1), L(99)])
    assert L(99) in e.value.keys and "l99" in str(e.value)
    assert_same(before, full_state(sm))
    # the smoother is usable afterwards: drop the offending landmark's factor and go on
    sm.remove_factors(lambda K: (K == L(99)).any(axis=1))
    sm.state.remove([L(99)])
    sm._changed()
    res = keep_marginalize(sm, [X(1)])
    assert X(1) in res.keys_M and not sm.exists(X(1))


def test_non_atomic_core_would_leak_first_estimates():
    """Why the transaction is needed: the elimination runs after x_R got its first estimates."""
    sm, poses, pts = windowed_smoother()
    add_weak_landmark(sm, pts)
    sm.optimize()
    no_fe = {k for k in sm.keys() if sm.state.first_estimate(k) is None}
    with pytest.raises(UnderconstrainedError):
        sm._marginalize([X(1), L(99)])  # the raw step, without the transaction
    leaked = {k for k in no_fe if sm.state.first_estimate(k) is not None}
    assert leaked, "expected the raw step to record first estimates before failing"


def test_failing_optimize_restores_everything(monkeypatch):
    sm, poses, pts = windowed_smoother()
    sm.insert(X(20), gtsam.Pose3(poses[5]).retract(np.full(6, 0.05)))
    sm.add_factors(RelativePose(), [[X(5), X(20)]], {"T": np.eye(4)[None]}, np.full(6, 0.01))
    before = full_state(sm)
    calls = {"n": 0}
    real = sm._cost

    def cost(cand=None):
        calls["n"] += 1
        if calls["n"] == 3:  # after one accepted step: values have already changed
            raise KeyboardInterrupt
        return real(cand)

    monkeypatch.setattr(sm, "_cost", cost)
    with pytest.raises(KeyboardInterrupt):
        sm.optimize()
    assert calls["n"] == 3
    assert_same(before, full_state(sm))
    monkeypatch.setattr(sm, "_cost", real)
    sm.optimize()
    assert np.abs(sm.estimate(X(5)).localCoordinates(sm.estimate(X(20)))).max() < 1e-3


def test_whole_update_in_a_transaction():
    """insert + add_factors + optimize + marginalize as one step; a failure rolls all of it back."""
    sm, poses, pts = windowed_smoother()
    before = full_state(sm)
    with pytest.raises(UnderconstrainedError):
        with sm.transaction():
            sm.insert(X(6), gtsam.Pose3(poses[5]))
            sm.add_factors(RelativePose(), [[X(5), X(6)]], {"T": np.eye(4)[None]}, np.full(6, 0.01))
            add_weak_landmark(sm, pts)
            sm.optimize()
            sm.marginalize([X(1), L(99)])
    assert_same(before, full_state(sm))
    assert not sm.exists(X(6)) and not sm.exists(L(99))
    # the caller drops the offending measurement and replays the step
    with sm.transaction():
        sm.insert(X(6), gtsam.Pose3(poses[5]))
        sm.add_factors(RelativePose(), [[X(5), X(6)]], {"T": np.eye(4)[None]}, np.full(6, 0.01))
        sm.optimize()
        keep_marginalize(sm, [X(1)])
    assert sm.exists(X(6)) and not sm.exists(X(1))


def test_snapshot_restore_roundtrip_and_independence():
    sm, poses, pts = windowed_smoother()
    before = full_state(sm)
    snap = sm.snapshot()
    sm.optimize()
    keep_marginalize(sm, [X(1)])
    sm.restore(snap)
    assert_same(before, full_state(sm))
    keep_marginalize(sm, [X(1)])  # mutating after a restore leaves the snapshot intact
    sm.restore(snap)
    assert_same(before, full_state(sm))


def test_policy_fallback_starts_from_a_clean_state(monkeypatch):
    """marginalize_clones retries without x_M's landmarks when the elimination fails; thanks to the atomic
    marginalize the failed attempt leaves no first estimates behind."""
    from dataclasses import replace

    import fejgraph.policies as policies

    # let the weak landmark reach the elimination
    monkeypatch.setattr(policies, "KERNEL_OPS", replace(policies.KERNEL_OPS, weak=lambda *a, **k: set()))
    sm, poses, pts = windowed_smoother()
    add_weak_landmark(sm, pts)
    sm.optimize()
    had_fe = {k for k in sm.keys() if sm.state.first_estimate(k) is not None}
    res = marginalize_clones(sm, Policy.MARG, [(X(1),)])
    assert res.fallback
    new_fe = {k for k in sm.keys() if sm.state.first_estimate(k) is not None} - had_fe
    assert new_fe == set(res.new_first_estimates) <= set(res.keys_R)


# ---------------------------------------------------------------------------- pruning
def test_states_leaving_the_window_are_pruned():
    """As states leave, their values, first estimates and factors go; slots are reused, so the state arrays,
    the factor groups and the priors stay bounded (bench/bench_soak.py measures it over 3,000 frames)."""
    from sims.vo_room import VoRoomConfig, build_vo_room
    from sims.vo_run import SmootherVoBackend, run_vo

    ds = build_vo_room(VoRoomConfig(camera="stereo", duration_s=10.0), 0, 0)
    backend = SmootherVoBackend(Variant.FEJ, ds.camera_model, False, 6)
    sizes, gone = {}, {}
    step = backend.step

    def spy(k, *a, **kw):
        ms = step(k, *a, **kw)
        sm = backend.smoother
        if k in (20, ds.n_frames - 1):
            st = sm.state
            sizes[k] = (len(st.slot), int(sum(a.has_fe.sum() for a in st._arr.values())),
                        sum(len(g) for g in sm.groups.values()), len(sm.priors),
                        {kind: len(a.used) for kind, a in st._arr.items()})
            gone[k] = set(sm.marginalized)
        return ms

    backend.step = spy
    run_vo(ds, backend)
    sm = backend.smoother
    (n30, fe30, f30, p30, cap30), (n_end, fe_end, f_end, p_end, cap_end) = sizes[20], sizes[ds.n_frames - 1]
    assert cap_end == cap30 and p_end == p30 == 1                   # no growth of the arrays; one prior
    assert n_end < 1.5 * n30 and f_end < 1.5 * f30 and fe_end < 1.5 * max(fe30, 10)
    assert len(gone[ds.n_frames - 1]) > 2 * len(gone[20])           # many states left in between ...
    st = sm.state
    assert all(k not in st for k in gone[ds.n_frames - 1])          # ... and none of them is still stored
    used = sum(int(a.used.sum()) for a in st._arr.values())
    assert used == len(st.slot) == sum(int(a.used.sum()) for a in st._arr.values())
    assert sum(int(a.has_fe.sum()) for a in st._arr.values()) == sum(st.first_estimate(k) is not None for k in st.keys())
    for g in sm.groups.values():                                     # no factor refers to a departed key
        assert not np.isin(g.keys, np.fromiter(gone[ds.n_frames - 1], np.int64)).any()


def test_rank_rtol_flags_a_landmark_seen_once_whose_huge_information_hides_its_null_direction():
    """A single measurement of a point 1e-4 m in front of the camera: information rank 2 of 3, but
    eigenvalues ~1e14, so the smallest computed one can exceed 1 / max_sigma^2; ``rank_rtol``
    tests it against the largest."""
    from fejgraph.policies import _weak, landmark_information

    sm, poses, pts = windowed_smoother()
    near = L(98)
    pose1 = poses[1] if isinstance(poses[1], gtsam.Pose3) else gtsam.Pose3(poses[1])
    sm.insert(near, np.asarray(pose1.transformFrom(np.array([1e-5, 2e-5, 1e-4]))))
    sm.add_factors(MonoProjection(), [[X(1), near]], {"z": np.array([[0.1, 0.2]])}, 1e-3)
    w = np.linalg.eigvalsh(landmark_information(sm, [near])[near])
    assert w[-1] > 1e12 and w[0] < 1e-12 * w[-1]
    assert near in _weak(sm, [near], 100.0, rank_rtol=1e-12)
    well = [k for k in sm.keys() if gtsam.Symbol(k).chr() == ord("l") and k != near][:5]
    assert not _weak(sm, well, 100.0, rank_rtol=1e-12)
