"""The engine's Schur path (fejgraph.engine.schur) and bulk camera factors (fejgraph.engine.camera_batch).

Checked against GTSAM itself: the bulk Jacobians and residuals against ``factor.linearize`` and
``factor.error`` and against numerical derivatives of ``unwhitenedError`` in GTSAM's chart; the
Schur solve and covariance against GTSAM's multifrontal elimination and ``Marginals`` on the same
window (first estimates, a marginal prior, frozen keys, factors that are not batched).
"""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fejgraph.engine import Smoother
from fejgraph.engine.dense import KeyLayout, fej_normal_equations
from fejgraph.engine.camera_batch import CameraBatch, describe, batch_signature
from fejgraph.engine.schur import SchurLayout, SchurSystem, eliminable_keys, schur_layout
from fejgraph.errors import UnknownKeyError
from fejgraph.variants import Variant

X = gtsam.symbol_shorthand.X
L = gtsam.symbol_shorthand.L

K_STEREO = gtsam.Cal3_S2Stereo(450.0, 440.0, 0.0, 320.0, 240.0, 0.12)
K_MONO = gtsam.Cal3_S2(400.0, 410.0, 0.7, 300.0, 200.0)
HUBER = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
CAUCHY = gtsam.noiseModel.mEstimator.Cauchy.Create(2.0)


def _models(m: int):
    iso = gtsam.noiseModel.Isotropic.Sigma(m, 0.8)
    diag = gtsam.noiseModel.Diagonal.Sigmas(np.linspace(0.5, 1.1, m))
    A = np.random.default_rng(3).standard_normal((m, m))
    full = gtsam.noiseModel.Gaussian.Covariance(A @ A.T + m * np.eye(m))
    return {"unit": gtsam.noiseModel.Unit.Create(m), "isotropic": iso, "diagonal": diag, "full": full,
            "huber": gtsam.noiseModel.Robust.Create(HUBER, iso), "cauchy": gtsam.noiseModel.Robust.Create(CAUCHY, diag)}


def _factor(kind, model, z, pose_key=1, point_key=2, body=None):
    if kind == "stereo":
        args = (gtsam.StereoPoint2(*z), model, pose_key, point_key, K_STEREO)
        return gtsam.GenericStereoFactor3D(*args) if body is None else gtsam.GenericStereoFactor3D(*args, body)
    args = (gtsam.Point2(*z), model, pose_key, point_key, K_MONO)
    return gtsam.GenericProjectionFactorCal3_S2(*args) if body is None else gtsam.GenericProjectionFactorCal3_S2(*args, body)


def _random_pose(rng, scale=0.3):
    return gtsam.Pose3(gtsam.Rot3.Expmap(scale * rng.standard_normal(3)), gtsam.Point3(*(scale * rng.standard_normal(3))))


def _case(rng, kind, model, outlier=False):
    """A factor with a point in front of the camera; ``outlier``: a measurement far from the projection."""
    pose = _random_pose(rng)
    q = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(2, 6)])
    p = pose.transformFrom(q)
    z = np.array([320.0, 300.0, 240.0]) if kind == "stereo" else np.array([300.0, 200.0])
    z = z + (40.0 if outlier else 2.0) * rng.standard_normal(len(z))
    return _factor(kind, model, z), pose, p


def _values(pose, p):
    v = gtsam.Values()
    v.insert(1, pose)
    v.insert(2, gtsam.Point3(*p))
    return v


def _batch(f):
    kind, cal, R, robust = describe(f)
    z = np.asarray(f.measured().vector() if kind == "stereo" else f.measured(), float)[None]
    return CameraBatch(kind, cal, R, robust, np.zeros(1, np.int64), np.zeros(1, np.int64), z)


@pytest.mark.parametrize("kind", ["stereo", "mono"])
@pytest.mark.parametrize("model", ["unit", "isotropic", "diagonal", "full", "huber", "cauchy"])
@pytest.mark.parametrize("outlier", [False, True])
def test_bulk_linearization_equals_gtsam(kind, model, outlier):
    rng = np.random.default_rng(hash((kind, model, outlier)) % 2**32)
    for _ in range(5):
        f, pose, p = _case(rng, kind, _models(3 if kind == "stereo" else 2)[model], outlier)
        assert batch_signature(f, 1, 2) is not None
        vals = _values(pose, p)
        Ab = np.asarray(f.linearize(vals).augmentedJacobian())
        T = pose.matrix()[None]
        b = _batch(f)
        e, (Hp, Hl) = b.whitened(T, p[None], T, p[None])
        A = np.concatenate([Hp, Hl], axis=2)[0]
        tol = 1e-9 * (1 + np.abs(Ab).max())
        assert np.allclose(A, Ab[:, :-1], atol=tol, rtol=1e-9)
        assert np.allclose(-e[0], Ab[:, -1], atol=tol, rtol=1e-9)
        assert b.errors(T, p[None])[0] == pytest.approx(f.error(vals), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("kind", ["stereo", "mono"])
def test_bulk_jacobians_match_numerical_derivatives(kind):
    """Unwhitened Jacobians (isotropic unit model) against central differences of GTSAM's
    ``unwhitenedError`` under ``Pose3.retract`` / point addition (GTSAM's chart)."""
    rng = np.random.default_rng(7)
    unit = gtsam.noiseModel.Unit.Create(3 if kind == "stereo" else 2)
    for _ in range(4):
        f, pose, p = _case(rng, kind, unit)
        T = pose.matrix()[None]
        _, (Hp, Hl) = _batch(f).whitened(T, p[None], T, p[None])
        h = 1e-6
        num_p = np.zeros_like(Hp[0])
        num_l = np.zeros_like(Hl[0])
        for j in range(6):
            d = np.zeros(6)
            d[j] = h
            num_p[:, j] = (f.unwhitenedError(_values(pose.retract(d), p))
                           - f.unwhitenedError(_values(pose.retract(-d), p))) / (2 * h)
        for j in range(3):
            d = np.zeros(3)
            d[j] = h
            num_l[:, j] = (f.unwhitenedError(_values(pose, p + d)) - f.unwhitenedError(_values(pose, p - d))) / (2 * h)
        assert np.allclose(Hp[0], num_p, atol=1e-4 * (1 + np.abs(num_p).max()))
        assert np.allclose(Hl[0], num_l, atol=1e-4 * (1 + np.abs(num_l).max()))


@pytest.mark.parametrize("kind", ["stereo", "mono"])
def test_bulk_fej_jacobian_at_first_estimate_residual_at_current(kind):
    """FEJ through the bulk path: A (and its robust weight) from the linearization point, e from the estimate."""
    rng = np.random.default_rng(11)
    model = _models(3 if kind == "stereo" else 2)["huber"]
    f, pose, p = _case(rng, kind, model, outlier=True)
    pose_lin, p_lin = pose.retract(0.02 * rng.standard_normal(6)), p + 0.05 * rng.standard_normal(3)
    e, (Hp, Hl) = _batch(f).whitened(pose.matrix()[None], p[None], pose_lin.matrix()[None], p_lin[None])
    at_lin = np.asarray(f.linearize(_values(pose_lin, p_lin)).augmentedJacobian())
    at_cur = np.asarray(f.linearize(_values(pose, p)).augmentedJacobian())
    assert np.allclose(np.concatenate([Hp, Hl], axis=2)[0], at_lin[:, :-1], rtol=1e-9, atol=1e-9)
    assert np.allclose(-e[0], at_cur[:, -1], rtol=1e-9, atol=1e-9)
    assert not np.allclose(at_lin[:, :-1], at_cur[:, :-1], rtol=1e-6)     # the two points do differ


@pytest.mark.parametrize("kind", ["stereo", "mono"])
def test_point_behind_camera_as_gtsam(kind):
    rng = np.random.default_rng(5)
    f, pose, _ = _case(rng, kind, _models(3 if kind == "stereo" else 2)["diagonal"])
    p = pose.transformFrom(np.array([0.2, -0.1, -3.0]))
    vals = _values(pose, p)
    Ab = np.asarray(f.linearize(vals).augmentedJacobian())
    T = pose.matrix()[None]
    e, (Hp, Hl) = _batch(f).whitened(T, p[None], T, p[None])
    assert not Hp.any() and not Hl.any() and not Ab[:, :-1].any()
    assert np.allclose(-e[0], Ab[:, -1])
    assert _batch(f).errors(T, p[None])[0] == pytest.approx(f.error(vals))


def test_signature_refuses_what_it_cannot_reproduce():
    iso = gtsam.noiseModel.Isotropic.Sigma(3, 1.0)
    body = gtsam.Pose3(gtsam.Rot3.Rz(0.1), gtsam.Point3(0.1, 0.0, 0.0))
    z = (330.0, 300.0, 250.0)
    assert batch_signature(_factor("stereo", iso, z), 1, 2) is not None
    tukey = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Tukey.Create(2.0), iso)
    assert batch_signature(_factor("stereo", tukey, z), 1, 2) is None                     # unsupported estimator
    assert batch_signature(_factor("stereo", gtsam.noiseModel.Constrained.All(3), z), 1, 2) is None


@pytest.mark.parametrize("kind", ["stereo", "mono"])
def test_body_p_sensor_found_and_reproduced(kind):
    """GTSAM's Python API hides ``body_P_sensor``; the probe finds it and the bulk path reproduces GTSAM."""
    rng = np.random.default_rng(9)
    body = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.3, -1.2, 0.4), gtsam.Point3(0.1, -0.05, 0.2))
    m = 3 if kind == "stereo" else 2
    model = _models(m)["huber"]
    z = (330.0, 300.0, 250.0) if kind == "stereo" else (310.0, 190.0)
    f = _factor(kind, model, z, body=body)
    sig = batch_signature(f, 1, 2)
    assert sig is not None and np.allclose(np.frombuffer(sig[4]).reshape(4, 4), body.matrix())
    wrong = batch_signature(f, 1, 2, body=np.eye(4))
    assert wrong is None
    pose = _random_pose(rng)
    p = pose.compose(body).transformFrom(np.array([0.3, -0.2, 4.0]))
    vals = _values(pose, p)
    kind_, cal, R, robust = describe(f)
    b = CameraBatch(kind_, cal, R, robust, None, None, np.asarray(z, float)[None], body.matrix())
    T = pose.matrix()[None]
    e, Hs = b.whitened(T, p[None], T, p[None])
    Ab = np.asarray(f.linearize(vals).augmentedJacobian())
    assert np.allclose(np.concatenate(Hs, axis=2)[0], Ab[:, :-1], rtol=1e-9, atol=1e-9)
    assert np.allclose(-e[0], Ab[:, -1], rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------- the Schur path in a window
def _window(rng, variant=Variant.FEJ, n_poses=6, n_points=90, mono_share=0.3, body=None):
    """A stereo+mono window on a circle, one pose marginalized (a marginal prior, first estimates)."""
    core = Smoother(variant)
    models = {"stereo": gtsam.noiseModel.Isotropic.Sigma(3, 1.0),
              "mono": gtsam.noiseModel.Robust.Create(HUBER, gtsam.noiseModel.Isotropic.Sigma(2, 1.0))}
    poses = [gtsam.Pose3(gtsam.Rot3.Ry(0.05 * i), gtsam.Point3(0.3 * i, 0.0, 0.0)) for i in range(n_poses)]
    points = [np.array([rng.uniform(-2, 3), rng.uniform(-1, 1), rng.uniform(4, 8)]) for _ in range(n_points)]
    vals = gtsam.Values()
    for i, P in enumerate(poses):
        vals.insert(X(i), P.retract(0.01 * rng.standard_normal(6)))
    for j, p in enumerate(points):
        vals.insert(L(j), gtsam.Point3(*(p + 0.05 * rng.standard_normal(3))))
    core.insert(vals)
    fs = [gtsam.PriorFactorPose3(X(0), poses[0], gtsam.noiseModel.Isotropic.Sigma(6, 1e-3))]
    for i in range(1, n_poses):
        fs.append(gtsam.BetweenFactorPose3(X(i - 1), X(i), poses[i - 1].between(poses[i]),
                                           gtsam.noiseModel.Isotropic.Sigma(6, 0.05)))
    extra = () if body is None else (body,)
    for i, P in enumerate(poses):
        Pc = P if body is None else P.compose(body)
        cam = gtsam.StereoCamera(Pc, K_STEREO)
        for j, p in enumerate(points):
            if (i + j) % 3 == 0 or (i == 0 and j >= 12):
                continue
            if rng.random() < mono_share:
                uv = gtsam.PinholeCameraCal3_S2(Pc, K_MONO).project(p) + rng.standard_normal(2)
                fs.append(gtsam.GenericProjectionFactorCal3_S2(gtsam.Point2(*uv), models["mono"], X(i), L(j), K_MONO,
                                                               *extra))
            else:
                z = cam.project(p).vector() + 0.5 * rng.standard_normal(3)
                fs.append(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(*z), models["stereo"], X(i), L(j), K_STEREO,
                                                      *extra))
    fs.append(gtsam.PriorFactorPoint3(L(n_points - 1), gtsam.Point3(*points[-1]), gtsam.noiseModel.Isotropic.Sigma(3, 0.5)))
    core.add_factors(fs)
    core.optimize()
    core.marginalize([X(0)])
    return core


def _perturbed(core, rng, scale=1e-2):
    d = gtsam.VectorValues()
    for k, dim in core.dims.items():
        d.insert(k, scale * rng.standard_normal(dim))
    return core.values.retract(d)


BODY = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.05, -0.03, 0.02), gtsam.Point3(0.05, 0.0, 0.02))


@pytest.mark.parametrize("variant,body", [(Variant.FEJ, None), (Variant.STANDARD, None), (Variant.FEJ, BODY)])
def test_schur_solve_equals_gtsam_elimination(variant, body):
    rng = np.random.default_rng(21)
    core = _window(rng, variant, body=body)
    lay = schur_layout(core)
    assert lay is not None and lay.batches is not None and lay.n_e >= 16
    n_camera = sum(isinstance(f, (gtsam.GenericStereoFactor3D, gtsam.GenericProjectionFactorCal3_S2))
                   for f in core.factors)
    assert len(lay.batches.slots) == n_camera    # every camera factor is evaluated in bulk
    assert L(89) in lay.e_index                  # a point with a factor that is not batched is still eliminated
    if variant is Variant.FEJ:
        assert core.first.size() and core.fe_slots
    vals = _perturbed(core, rng)
    for lam in (1e-9, 1e-4, 1.0):
        a = SchurSystem(lay, vals, core.first, None).solve(lam)
        b = core._graph_system(vals, False).solve(lam)
        scale = max(np.abs(b.at(k)).max() for k in core.dims)
        assert max(np.abs(a.at(k) - b.at(k)).max() for k in core.dims) <= 1e-8 * scale


def _linear_custom(keys, rows, seed):
    """A ``CustomFactor`` on ``keys`` (Pose3 and Point3 keys) with fixed random Jacobians: its residual is
    linear in each point and in each pose's translation."""
    rng = np.random.default_rng(seed)
    n_keys = len(keys)
    Js = [rng.standard_normal((rows, 6 if gtsam.symbolChr(k) == ord("x") else 3)) for k in keys]
    c = rng.standard_normal(rows)

    def err(this, values, H):
        e = -c.copy()
        for a, k in enumerate(keys):
            v = values.atPose3(k).translation() if gtsam.symbolChr(k) == ord("x") else values.atPoint3(k)
            e += Js[a][:, 3:] @ v if Js[a].shape[1] == 6 else Js[a] @ v
            if H is not None:
                H[a] = Js[a]
        return e

    assert n_keys == len(Js)
    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(rows, 0.5), list(keys), err)


@pytest.mark.parametrize("variant", [Variant.FEJ, Variant.STANDARD])
def test_schur_blocks_of_factors_of_every_shape(variant):
    """Factors on an eliminated key that are not batched, of several shapes (the eliminated key first, in
    the middle, alone; two and three keys; different row counts), interleaved in slot order: the blocks
    read for the Schur path give GTSAM's step."""
    rng = np.random.default_rng(27)
    core = _window(rng, variant)
    shapes = [((L(20), X(2)), 2), ((X(1), L(21), X(3)), 3), ((L(22),), 4), ((X(4), L(23)), 2), ((L(24), X(5)), 2),
              ((X(2), L(25), X(4)), 1)]
    core.add_factors([_linear_custom(keys, rows, t) for t, (keys, rows) in enumerate(shapes)])
    lay = schur_layout(core)
    assert lay is not None and all(L(j) in lay.e_index for j in range(20, 26))
    readers = [r for r in (lay.free_e, lay.fe_e) if r is not None]
    assert sum(len(r.groups) for r in readers) >= 5       # one group per (rows, key dimensions) pattern
    vals = _perturbed(core, rng)
    for lam in (1e-6, 1e-2):
        a = SchurSystem(lay, vals, core.first, None).solve(lam)
        b = core._graph_system(vals, False).solve(lam)
        scale = max(np.abs(b.at(k)).max() for k in core.dims)
        assert max(np.abs(a.at(k) - b.at(k)).max() for k in core.dims) <= 1e-8 * scale


def _dense_reference(core, vals):
    """``(keys, layout, H, g)``: the window's dense FEJ normal equations at ``vals`` over all keys."""
    keys = list(core.dims)
    kl = KeyLayout(keys, core.dims)
    H, g = fej_normal_equations(core._free_g, core._fe_j, core._fe_h, vals, core.first, kl)
    return keys, kl, H, g


def test_schur_with_frozen_keys_and_error():
    rng = np.random.default_rng(22)
    core = _window(rng)
    lay0 = core._schur()
    core.freeze([X(2), L(3)])
    lay = core._schur()
    assert lay is not lay0                      # freezing invalidates the cached layout
    assert L(3) not in lay.e_index
    vals = _perturbed(core, rng)
    a = SchurSystem(lay, vals, core.first, None).solve(1e-3)
    assert not a.at(X(2)).any() and not a.at(L(3)).any()
    # reference: the dense FEJ normal equations without the frozen columns, (H + lambda I) dx = g
    keys, kl, H, g = _dense_reference(core, vals)
    free = np.concatenate([np.arange(o, o + d) for k, o, d in zip(keys, kl.offsets, kl.dims_list)
                           if k not in core.frozen])
    dx = np.zeros(kl.n)
    dx[free] = np.linalg.solve(H[np.ix_(free, free)] + 1e-3 * np.eye(len(free)), g[free])
    mine = np.concatenate([a.at(k) for k in keys])
    assert np.abs(mine - dx).max() <= 1e-8 * np.abs(dx).max()
    assert lay.error(vals) == pytest.approx(core.error(vals), rel=1e-10)
    core.thaw([X(2)])
    assert core.frozen == {L(3)} and X(2) in core._schur().r_offset
    with pytest.raises(UnknownKeyError):
        core.freeze([X(99)])


def test_schur_covariance_equals_gtsam_marginals():
    rng = np.random.default_rng(23)
    core = _window(rng)
    keys = [X(1), X(4), L(2), L(89), L(40)]
    fast = {k: core.covariance(k) for k in keys}
    core.schur = False
    core._changed()
    for k in keys:
        ref = core.covariance(k)
        assert np.allclose(fast[k], ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


def test_optimize_same_with_and_without_schur():
    out = []
    for schur in (True, False):
        core = _window(np.random.default_rng(24), Variant.FEJ)
        core.schur = schur
        core.values = _perturbed(core, np.random.default_rng(1), 5e-3)
        core.optimize()
        out.append(core.values)
    for k in out[1].keys():
        assert np.allclose(out[0].atPose3(k).matrix() if gtsam.symbolChr(k) == ord("x") else out[0].atPoint3(k),
                           out[1].atPose3(k).matrix() if gtsam.symbolChr(k) == ord("x") else out[1].atPoint3(k),
                           atol=1e-8)


def test_few_points_take_gtsam_path():
    core = _window(np.random.default_rng(25), n_points=20)
    assert 0 < len(eliminable_keys(core)) < 16 and schur_layout(core) is None


def test_camera_signatures_found_only_when_a_layout_is_built():
    """The bulk probe of the camera factors runs when a Schur layout is built, not for a window with
    too few eliminable keys; built later, the layout batches every camera factor."""
    core = _window(np.random.default_rng(25), n_points=20)
    assert schur_layout(core) is None
    table = core.__dict__["_slot_table"]
    assert not (table.sig >= 0).any() and table._pending
    lay = SchurLayout(core, core.version, eliminable_keys(core))
    n_camera = sum(isinstance(f, (gtsam.GenericStereoFactor3D, gtsam.GenericProjectionFactorCal3_S2))
                   for f in core.factors)
    assert lay.batches is not None and len(lay.batches.slots) == n_camera and not table._pending


def test_schur_error_follows_the_values_passed():
    """The camera factors' values are read once per ``gtsam.Values`` passed: alternating between two
    estimates gives GTSAM's error at each."""
    rng = np.random.default_rng(28)
    core = _window(rng)
    lay = schur_layout(core)
    v1, v2 = _perturbed(core, rng), _perturbed(core, rng)
    for v in (v1, v2, v1, core.values, v2):
        assert lay.error(v) == pytest.approx(core.error(v), rel=1e-10)


def test_diagonal_damping_same_step_on_every_solve_path():
    """GTSAM's diagonal damping ``lambda max(diag(H), floor)``: the Schur path, GTSAM's elimination
    and the dense reference give the same step."""
    from dataclasses import replace

    rng = np.random.default_rng(26)
    core = _window(rng)
    core.lm = replace(core.lm, diagonal_damping=True, min_diagonal=1e-9)
    vals = _perturbed(core, rng)
    lay = schur_layout(core)
    a = SchurSystem(lay, vals, core.first, None, core._min_diagonal()).solve(0.3)
    b = core._graph_system(vals, False).solve(0.3)
    keys, _, H, g = _dense_reference(core, vals)
    dx = np.linalg.solve(H + 0.3 * np.diag(np.maximum(np.diag(H), 1e-9)), g)
    for sol in (a, b):
        mine = np.concatenate([sol.at(k) for k in keys])
        assert np.abs(mine - dx).max() <= 1e-8 * np.abs(dx).max()
    plain = SchurSystem(lay, vals, core.first, None).solve(0.3)
    assert np.abs(np.concatenate([plain.at(k) for k in keys]) - dx).max() > 1e-3 * np.abs(dx).max()
