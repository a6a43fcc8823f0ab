"""fejgraph.frontend.mono_tracker: gate, triangulation and restarts of the shared monocular front end."""
import numpy as np
import pytest

from fejgraph.frontend.mono_tracker import MonoFeatureTracker, TrackerCounts, camera_point

P = np.array([0.3, -0.2, 6.0])  # a feature 6 m ahead


def cam(x: float) -> np.ndarray:
    """T_world_cam looking along world z, shifted by x."""
    T = np.eye(4)
    T[0, 3] = x
    return T


def z_of(T, p=P):
    pc = camera_point(T, p)
    return pc[:2] / pc[2]


def tracker(**kw):
    args = dict(min_obs=3, min_parallax_deg=1.0, min_depth_m=0.2, max_depth_m=60.0,
                gate_sigma=np.full(2, 1.0 / 450.0), gate_chi2=13.8)
    args.update(kw)
    return MonoFeatureTracker(**args)


def run_frames(tr, xs, landmarks, z_fn=z_of):
    out = []
    cams = {}
    for k, x in enumerate(xs):
        cams[k] = cam(x)
        out.append(tr.observe(k, dict(cams), [7], np.array([z_fn(cams[k])]), landmarks.__getitem__))
        landmarks.update(out[-1][1])
    return out


def test_waits_for_views_and_parallax_then_triangulates_with_all_views():
    tr, lms = tracker(), {}
    # 0.2 m steps at 6 m: 1.9 deg per step, so the third view triggers
    out = run_frames(tr, [0.0, 0.2, 0.4, 0.6], lms)
    assert out[0] == ([], {}) and out[1] == ([], {})
    obs, new = out[2]
    assert len(new) == 1 and [o[0] for o in obs] == [0, 1, 2]
    (key, p), = new.items()
    np.testing.assert_allclose(p, P, atol=1e-9)
    ((k3, key3, z3),), new3 = out[3]
    assert (k3, key3, new3) == (3, key, {}) and np.array_equal(z3, z_of(cam(0.6)))  # tested, kept
    assert tr.counts.landmarks == 1 and tr.counts.tested == 1


def test_too_little_parallax_keeps_the_feature_pending():
    tr, lms = tracker(min_parallax_deg=5.0), {}
    out = run_frames(tr, [0.0, 0.01, 0.02, 0.03], lms)
    assert all(o == ([], {}) for o in out) and tr.counts.landmarks == 0


def test_gate_rejects_a_wrong_observation_and_counts_it():
    counts = TrackerCounts()
    tr, lms = tracker(counts=counts), {}
    run_frames(tr, [0.0, 0.2, 0.4], lms)
    (key,) = lms
    T = cam(0.6)
    bad = z_of(T) + 0.05  # 22 px off
    obs, _ = tr.observe(3, {3: T}, [7], np.array([bad]), lms.__getitem__)
    assert obs == [] and counts.rejected_chi2 == 1 and counts.tested == 1
    behind = {key: np.array([0.3, -0.2, -6.0])}
    obs, _ = tr.observe(4, {4: T}, [7], np.array([z_of(T)]), behind.__getitem__)
    assert obs == [] and counts.rejected_depth == 1


def test_inconsistent_views_restart_the_track():
    tr, lms = tracker(), {}
    zs = iter([z_of(cam(0.0)), z_of(cam(0.2)), z_of(cam(0.4)) + np.array([0.0, 0.02])])  # off the epipolar line
    out = run_frames(tr, [0.0, 0.2, 0.4], lms, z_fn=lambda T: next(zs))
    assert out[2] == ([], {}) and tr.counts.rejected_triangulation == 1


def test_forget_restarts_the_feature_under_a_new_key():
    tr, lms = tracker(), {}
    run_frames(tr, [0.0, 0.2, 0.4], lms)
    (old,) = lms
    tr.forget([old, 12345])  # an unknown key is ignored
    assert tr.counts.restarted == 1
    cams = {k: cam(x) for k, x in enumerate([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])}
    new = {}
    for k in (3, 4, 5):
        new.update(tr.observe(k, {i: cams[i] for i in range(3, k + 1)}, [7], np.array([z_of(cams[k])]),
                              lms.__getitem__)[1])
    assert len(new) == 1 and old not in new


def test_needs_two_views():
    with pytest.raises(ValueError, match="min_obs"):
        tracker(min_obs=1)
