"""GTSAM-native back ends (LOCK and BATCH) on short VO-room runs.

The inline driver (:func:`frame_inputs`) guesses each pose from the true relative motion
composed onto the back end's estimate plus small seeded noise, and each landmark from a
stereo back-projection or a mono triangulation at the estimated poses: fine for testing
the back ends, never for the experiments (DESIGN.md, initialization).
"""
from __future__ import annotations

from functools import lru_cache

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from fejgraph.backends.factors import GtsamFactorBuilder
from fejgraph.backends.gtsam_vo import Isam2BatchBackend, LmBatchBackend, LockBatchBackend, LockIncrementalBackend
from fejgraph.backends.measurements import DistanceObs, MonoObs, PosePrior, StereoObs
from fejgraph.errors import MarginalizedKeyError, UnderconstrainedError, UnknownKeyError
from fejgraph.gtsam_smoothers import batch_fixed_lag_covariance, gtsam_errors, smoother_graph, translate_gtsam_error
from sims.vo_room import VoRoomConfig, backproject_stereo, build_vo_room

PRIOR_SIGMAS = np.full(6, 1e-3)


@lru_cache(maxsize=None)
def dataset(camera: str, duration_s: float):
    return build_vo_room(VoRoomConfig(camera=camera, duration_s=duration_s), 0, 0)


def frame_inputs(ds, estimate=None, seed: int = 0, mono_min_views: int = 2):
    """Per frame (k, pose_key, guess, new_landmarks, measurements), seeded.

    Guesses follow the estimate, not the truth: ``guess_k = est_{k-1} (T_true_{k-1}^-1 T_true_k)``
    retracted by small noise, ``estimate(key)`` being the back end's pose (the true pose
    if None). A stereo landmark is back-projected from the guess of its first frame. A
    mono landmark enters once it has ``min(mono_min_views, max(k + 1, 2))`` views (all
    added then), triangulated from the estimates of those views: two-view landmarks
    (0.2 m baseline at 8-12 m depth, near-planar walls) are so weak that LM pushes some
    tens of metres out and GTSAM's solvers and ``Marginals`` raise within 1 s.
    """
    rng = np.random.default_rng([2, seed])
    cm = ds.camera_model
    stereo = ds.config.camera == "stereo"
    K_unit = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)
    pending: dict[int, list[MonoObs]] = {}
    started: set[int] = set()
    guesses: dict[int, gtsam.Pose3] = {}
    for k in range(ds.n_frames):
        T_true = ds.pose3(k)
        if k == 0:
            guess = T_true
        else:
            prev = estimate(X(k - 1)) if estimate is not None else ds.pose3(k - 1)
            guess = prev.compose(ds.pose3(k - 1).between(T_true)).retract(
                np.r_[rng.normal(0, 0.002, 3), rng.normal(0, 0.01, 3)])
        guesses[X(k)] = guess
        meas, new = [], {}
        if k == 0:
            meas.append(PosePrior(X(0), T_true, PRIOR_SIGMAS))
        if k == 1 and not stereo:
            d = np.linalg.norm(ds.T_world_cam[1, :3, 3] - ds.T_world_cam[0, :3, 3])
            meas.append(DistanceObs(X(0), X(1), float(d), 1e-3))
        fr = ds.frames[k]
        for tid, z in zip(fr.track_ids, fr.z):
            lk = L(int(tid))
            if stereo:
                if lk not in started:
                    started.add(lk)
                    new[lk] = guess.transformFrom(backproject_stereo(z, cm))
                meas.append(StereoObs(X(k), lk, z))
                continue
            obs = MonoObs(X(k), lk, z)
            if lk in started:
                meas.append(obs)
                continue
            views = pending.setdefault(lk, [])
            views.append(obs)
            if len(views) >= min(mono_min_views, max(k + 1, 2)):
                started.add(lk)
                poses = [guess if o.pose_key == X(k) else (estimate or guesses.get)(o.pose_key) for o in views]
                new[lk] = np.asarray(gtsam.triangulatePoint3(poses, K_unit, [o.z for o in views], 1e-9, True))
                meas += pending.pop(lk)
        yield k, X(k), guess, new, meas


def run(ds, backend, n_frames=None, covariance_every=1):
    """Drive ``backend``; return (step ms list, final k, list of (k, cov) of the newest pose)."""
    times, covs = [], []
    for k, xk, guess, new, meas in frame_inputs(ds, backend.pose):
        if n_frames is not None and k >= n_frames:
            break
        times.append(backend.step(k, xk, guess, new, meas))
        if k % covariance_every == 0:
            covs.append((k, backend.covariance(xk)))
    return times, k, covs


def assert_spd(P):
    assert P.shape == (6, 6)
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    assert np.linalg.eigvalsh(P).min() > 0


def pose_error(ds, backend, k):
    """(position error [m], NEES) of pose k: xi = T_est.localCoordinates(T_true), DESIGN.md."""
    xi = backend.pose(X(k)).localCoordinates(ds.pose3(k))
    return np.linalg.norm(xi[3:]), float(xi @ np.linalg.solve(backend.covariance(X(k)), xi))


BACKENDS = {
    "lock-batch": lambda cm, w: LockBatchBackend(cm, window=w),
    "lock-incremental": lambda cm, w: LockIncrementalBackend(cm, window=w),
    "batch-isam2": lambda cm, w: Isam2BatchBackend(cm),
    "batch-lm": lambda cm, w: LmBatchBackend(cm),
}


@pytest.mark.parametrize("name", list(BACKENDS))
@pytest.mark.parametrize("window", [40, 3])
def test_stereo_runs_to_end(name, window):
    """Window 3: tracks of up to 6 frames outlive it, so without re-stamping a landmark expires while
    still observed (checked: both LOCK back ends then fail at l4). Window 5 would not show it: a
    landmark stamped only at k0 is marginalized at k0 + 5, after that update's factors joined it."""
    ds = dataset("stereo", 8.0)
    be = BACKENDS[name](ds.camera_model, window)
    times, k_last, covs = run(ds, be, covariance_every=5)
    assert k_last == ds.n_frames - 1 and len(times) == ds.n_frames
    assert all(t >= 0 for t in times)
    # Stereo VO at 8-12 m depth with a 0.12 m baseline drifts: sigma_pos is ~0.2 m after 1 s and
    # ~0.7 m after 8 s, so the final error is judged against the reported covariance.
    err, nees = pose_error(ds, be, k_last)
    # LOCK with a tiny window is overconfident (iSAM2's marginals carry no linearization point)
    assert err < 1.0 and nees < (30.0 if window > 3 else 100.0), (err, nees)
    for _, P in covs:
        assert_spd(P)
    if window == 3 and name.startswith("lock"):
        assert ds.track_lengths.max() >= window + 2
        active = set(be.smoother.timestamps().keys())
        assert X(k_last - 3) not in active and X(k_last - 2) in active


def test_lock_batch_covariance_equals_fresh_marginals():
    """Before any marginalization, the helper equals Marginals of the same factors at the same estimate."""
    ds = dataset("stereo", 8.0)
    be = LockBatchBackend(ds.camera_model, window=40)
    builder = GtsamFactorBuilder(ds.camera_model)
    graph = gtsam.NonlinearFactorGraph()
    for k, xk, guess, new, meas in frame_inputs(ds, be.pose):
        be.step(k, xk, guess, new, meas)
        graph.push_back(builder.graph(meas))
        if k == 12:
            break
    assert smoother_graph(be.smoother).size() == graph.size()
    est = be.smoother.calculateEstimate()
    ref = gtsam.Marginals(graph, est)
    for key in (X(12), X(6)):
        np.testing.assert_allclose(be.covariance(key), ref.marginalCovariance(key), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(batch_fixed_lag_covariance(be.smoother, X(0)), ref.marginalCovariance(X(0)),
                               rtol=1e-6, atol=1e-14)


@pytest.mark.parametrize("name", ["batch-isam2", "batch-lm"])
def test_batch_is_at_the_full_graph_optimum(name):
    """The BATCH references sit at a minimum of the whole history: LM started there barely moves.

    (LM started from the raw guesses instead stops in a different, worse spot, 0.26 m away.)
    """
    ds = dataset("stereo", 8.0)
    be = BACKENDS[name](ds.camera_model, None)
    builder = GtsamFactorBuilder(ds.camera_model)
    graph = gtsam.NonlinearFactorGraph()
    for k, xk, guess, new, meas in frame_inputs(ds, be.pose):
        be.step(k, xk, guess, new, meas)
        graph.push_back(builder.graph(meas))
    est = be.smoother.calculateEstimate()
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-10)
    lm = gtsam.LevenbergMarquardtOptimizer(graph, est, params).optimize()
    assert graph.error(est) < graph.error(lm) + 0.05
    k = ds.n_frames - 1
    d = lm.atPose3(X(k)).localCoordinates(be.pose(X(k)))
    P = gtsam.Marginals(graph, lm).marginalCovariance(X(k))
    mahalanobis = np.sqrt(d @ np.linalg.solve(P, d))
    print(name, "distance to the optimum in sigmas:", mahalanobis)
    assert mahalanobis < (0.03 if name == "batch-isam2" else 0.02)  # iSAM2: <= 5 GN steps per frame
    assert np.linalg.norm(be.covariance(X(k)) - P) < 2e-2 * np.linalg.norm(P)


@pytest.mark.parametrize("name", list(BACKENDS))
def test_mono_smoke(name):
    """Mono, scale from one DistanceObs (the position sigma reaches ~2-5 m in 10 s: scale drift); 4 s keep CI short."""
    ds = dataset("mono", 4.0)
    be = BACKENDS[name](ds.camera_model, 40)
    times, k_last, covs = run(ds, be, covariance_every=25)
    assert k_last == ds.n_frames - 1
    err, nees = pose_error(ds, be, k_last)
    assert err < 5.0 and nees < 30.0, (err, nees)
    for _, P in covs:
        assert_spd(P)


def test_errors_are_typed_and_name_the_key():
    ds = dataset("mono", 10.0)
    cm = ds.camera_model
    prior = PosePrior(X(0), gtsam.Pose3(), PRIOR_SIGMAS)
    one_view = MonoObs(X(0), L(7), np.array([0.1, 0.0]))  # a single view leaves the depth free
    be = Isam2BatchBackend(cm)
    with pytest.raises(UnderconstrainedError) as ei:
        be.step(0, X(0), gtsam.Pose3(), {L(7): np.array([1.0, 0.0, 10.0])}, [prior, one_view])
    assert ei.value.keys == (L(7),) and "l7" in str(ei.value)
    assert isinstance(ei.value.__cause__, RuntimeError)

    be = LockBatchBackend(cm, window=40)
    be.step(0, X(0), gtsam.Pose3(), {}, [prior])
    with pytest.raises(UnderconstrainedError):  # a landmark without measurement
        be.step(1, X(1), gtsam.Pose3(), {L(3): np.ones(3)}, [])
    with pytest.raises(UnknownKeyError, match="l9"):
        be.pose(L(9))
    with pytest.raises(UnknownKeyError, match="x5"):
        Isam2BatchBackend(cm).covariance(X(5))  # iSAM2's message names no key
    err = translate_gtsam_error(RuntimeError('Attempting to at the key "x4", which does not exist in the Values.'))
    assert isinstance(err, UnknownKeyError) and "x4" in str(err)


def test_nested_gtsam_errors_keep_the_typed_error():
    """A typed error raised inside an inner ``gtsam_errors`` passes the outer one unchanged (keys kept)."""
    with pytest.raises(UnderconstrainedError) as ei:
        with gtsam_errors(X(1)):
            with gtsam_errors():
                raise RuntimeError(f"Indeterminant linear system detected while working near variable {L(7)}")
    assert ei.value.keys == (L(7),) and "l7" in str(ei.value)
    assert isinstance(ei.value.__cause__, RuntimeError)


@pytest.mark.parametrize("name", ["lock-batch", "lock-incremental"])
def test_marginalized_key_is_rejected(name):
    ds = dataset("stereo", 8.0)
    be = BACKENDS[name](ds.camera_model, 3)
    run(ds, be, n_frames=6, covariance_every=100)
    with pytest.raises(MarginalizedKeyError, match="x0"):
        be.step(6, X(6), ds.pose3(6), {}, [DistanceObs(X(0), X(6), 1.0, 0.1)])
    for query in (be.pose, be.covariance):
        with pytest.raises(MarginalizedKeyError, match="x0"):
            query(X(0))
