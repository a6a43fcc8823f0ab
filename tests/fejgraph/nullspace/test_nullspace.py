"""Nullspace diagnostics: measured nullity of BATCH / STANDARD / FEJ in both charts (DESIGN.md).

Expected (Dong-Si & Mourikis eq. 21, 37; Chen et al. eq. 48, 71):
stereo VO 6/3/6, mono VO 7/3/7 in both charts; VINS 4/1/4 in GTSAM's chart, 4/3/4 in the world chart.
"""
from __future__ import annotations

import functools
import json

import gtsam
import numpy as np
import pytest

from custom_factors.kernels import MonoProjection, StereoProjection
from custom_factors.lie import se3_exp, so3_exp, so3_log
from fejgraph.nullspace import (CHARTS, PROBLEMS, VARIANTS, analytic_nullspace, make_problem, nullspace_report,
                                nullspace_summary, numerical_rank, pose_jacobian_to_world, pose_tangent_to_gtsam,
                                pose_tangent_to_world, stack_jacobian)
from fejgraph.variants import Variant

EXPECTED = {
    "vo-stereo": {"gtsam": (6, 3, 6), "world": (6, 3, 6)},
    "vo-mono": {"gtsam": (7, 3, 7), "world": (7, 3, 7)},
    "vins": {"gtsam": (4, 1, 4), "world": (4, 3, 4)},
}


@functools.lru_cache(maxsize=None)
def summary(problem):
    return nullspace_summary(problem, seed=0)


@functools.lru_cache(maxsize=None)
def problem(name):
    return make_problem(name, seed=0)


@pytest.mark.parametrize("name", PROBLEMS)
def test_counts_both_charts(name):
    s = summary(name)
    assert (s["batch"], s["standard"], s["fej"]) == EXPECTED[name]["gtsam"]
    w = s["world"]
    assert (w["batch"], w["standard"], w["fej"]) == EXPECTED[name]["world"]
    json.dumps(s, allow_nan=False)          # what the CLI prints
    for chart in CHARTS:
        for v in VARIANTS:
            d = s["details"][chart][v.value]
            assert d["rank"] + d["nullity"] == d["dim"]
            assert d["rank"] == d["rank_svd"], (chart, v)          # pivoted QR agrees with the SVD
            assert d["gap"] is None or d["gap"] > 1e6, (chart, v, d["gap"])
            assert d["analytic_in_nullspace"] == d["nullity"], (chart, v)   # the null space is all analytic


@pytest.mark.parametrize("name", PROBLEMS)
def test_analytic_directions_null_for_batch_and_fej(name):
    s = summary(name)
    for chart in CHARTS:
        for v in ("batch", "fej"):
            d = s["details"][chart][v]
            for direction, r in d["relative_residuals"].items():
                assert r < 1e-8, (chart, v, direction, r)
            assert sum(d["in_nullspace"].values()) == d["nullity"]


@pytest.mark.parametrize("name", PROBLEMS)
def test_jacobians_are_the_real_smoothers(name):
    """fejgraph.engine.Smoother of each variant, after marginalizing x_M: its information matrix over the
    states left is the Schur complement of ``J^T J`` (J = NullspaceProblem.jacobian) on x_M, its null space
    has the expected dimension and holds the analytic directions for BATCH and FEJ."""
    p = problem(name)
    off = np.cumsum([0] + [p.key_dims[k] for k in p.ordering])
    cols = {k: np.arange(off[i], off[i + 1]) for i, k in enumerate(p.ordering)}
    for v, expected in zip(VARIANTS, EXPECTED[name]["gtsam"]):
        keys, Lam = p.information(v)
        J = p.jacobian(v)
        A = J.T @ J
        r = np.concatenate([cols[k] for k in keys])
        if v is Variant.BATCH:
            assert keys == p.ordering
            S = A
        else:
            assert set(keys) == set(p.ordering) - p.marginalized
            m = np.concatenate([cols[k] for k in p.ordering if k in p.marginalized])
            S = A[np.ix_(r, r)] - A[np.ix_(r, m)] @ np.linalg.solve(A[np.ix_(m, m)], A[np.ix_(m, r)])
        assert np.abs(Lam - S).max() < 1e-12 * np.abs(S).max(), v
        w = np.linalg.eigvalsh(Lam)
        assert int(np.sum(w < 1e-15 * w[-1])) == expected, (v, w[:expected + 1] / w[-1])
        N = analytic_nullspace(p.state_point(v), p.kinds, p.key_dims, keys, "gtsam", p.directions)
        for direction, n in N.items():
            rel = np.linalg.norm(Lam @ n, axis=0) / (np.linalg.norm(Lam, 2) * np.linalg.norm(n, axis=0))
            if v is not Variant.STANDARD:
                assert rel.max() < 1e-12, (v, direction, rel)


def test_first_estimates_come_from_the_smoother():
    """FEJ: every blanket state but the biases gets a first estimate at x(k) (DESIGN, "FEJ semantics");
    STANDARD and BATCH none; S_m is linearized at x(k) unless nothing is marginalized (BATCH)."""
    p = problem("vins")
    fej, _ = p.smoother(Variant.FEJ)
    assert {int(k) for k in fej.first.keys()} == {k for k in p.blanket if p.kinds[k] != "bias"}
    for k in fej.first.keys():
        np.testing.assert_array_equal(p.points(Variant.FEJ)[1][k], p.old[k])
    assert not p.smoother(Variant.STANDARD)[0].first.size() and not p.smoother(Variant.BATCH)[0].first.size()
    x0 = min(p.marginalized)
    np.testing.assert_array_equal(p.points("standard")[0][x0], p.old[x0])
    np.testing.assert_array_equal(p.points("batch")[0][x0], p.new[x0])
    with pytest.raises(ValueError, match="variant must be one of"):
        p.jacobian(Variant.FIXED)


def test_standard_loses_the_right_directions():
    for name in ("vo-stereo", "vo-mono"):
        for chart in CHARTS:
            d = summary(name)["details"][chart]["standard"]
            assert d["relative_residuals"]["translation"] < 1e-8
            assert d["relative_residuals"]["rotation"] > 1e-5          # about 1e-3 measured
            assert d["in_nullspace"]["rotation"] == 0
            if name == "vo-mono":
                assert d["relative_residuals"]["scale"] > 1e-5 and d["in_nullspace"]["scale"] == 0
    g = summary("vins")["details"]["gtsam"]["standard"]
    w = summary("vins")["details"]["world"]["standard"]
    assert g["in_nullspace"] == {"translation": 1, "yaw": 0}
    assert w["in_nullspace"] == {"translation": 3, "yaw": 0}
    assert w["relative_residuals"]["translation"] < 1e-8 and w["relative_residuals"]["yaw"] > 1e-6


def test_vins_gtsam_standard_keeps_translation_along_rotation_change_of_blanket_pose():
    """GTSAM chart: translation d enters pose 1 as R1^T d for both of its estimates, so only
    R1(k)^T d = R1(k')^T d survives: d along the axis of R1(k') R1(k)^T."""
    p = problem("vins")
    _, s, Vt = np.linalg.svd(p.jacobian("standard", "gtsam"))
    n = Vt[-1]
    off = np.cumsum([0] + [p.key_dims[k] for k in p.ordering])
    col = dict(zip(p.ordering, off[:-1]))
    lk = int(gtsam.symbol_shorthand.L(0))
    d = n[col[lk]:col[lk] + 3] / np.linalg.norm(n[col[lk]:col[lk] + 3])
    x1 = int(gtsam.symbol_shorthand.X(1))
    axis = so3_log(p.new[x1][:3, :3] @ p.old[x1][:3, :3].T)
    assert abs(d @ axis) / np.linalg.norm(axis) > 1 - 1e-6


def _world_retract(T, xi):
    """World chart: (R Exp(w), t + dt)."""
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ so3_exp(xi[:3])
    out[:3, 3] = T[:3, 3] + xi[3:]
    return out


def test_chart_conversion_projection_numeric():
    rng = np.random.default_rng(3)
    T_bc = se3_exp(np.array([0.1, -0.2, 0.05, 0.05, -0.02, 0.01]))
    for kernel in (MonoProjection(T_body_cam=T_bc), StereoProjection(500.0, 500.0, 207.1, 207.1, 0.12)):
        T = se3_exp(rng.normal(0, 0.5, 6))[None]
        p_w = (T[0] @ T_bc @ np.array([0.3, -0.2, 6.0, 1.0]))[:3][None]
        z = {"z": np.zeros((1, kernel.residual_dim))}
        _, (H_pose, _) = kernel.evaluate(z, (T, p_w))
        H_world = pose_jacobian_to_world(H_pose[0], T[0, :3, :3])
        num = np.zeros_like(H_world)
        h = 1e-6
        for i in range(6):
            dx = np.zeros(6)
            dx[i] = h
            ep, _ = kernel.evaluate(z, (_world_retract(T[0], dx)[None], p_w), jacobians=False)
            em, _ = kernel.evaluate(z, (_world_retract(T[0], -dx)[None], p_w), jacobians=False)
            num[:, i] = (ep[0] - em[0]) / (2 * h)
        np.testing.assert_allclose(H_world, num, rtol=1e-6, atol=1e-6 * np.abs(num).max())
        assert not np.allclose(H_pose[0], num, atol=1e-3 * np.abs(num).max())   # the charts do differ


def test_chart_conversion_imu_numeric():
    p = problem("vins")
    f = p.natives[1].factor
    keys = [int(k) for k in f.keys()]
    pt = {k: p.new[k] for k in keys}
    from fejgraph.nullspace.problem import _to_values
    A, _ = f.linearize(_to_values(pt, p.kinds)).jacobian()
    c = 0
    for k in keys:
        d = p.key_dims[k]
        if p.kinds[k] == "pose":
            H_world = pose_jacobian_to_world(A[:, c:c + d], pt[k][:3, :3])
            num = np.zeros_like(H_world)
            h = 1e-6
            for i in range(6):
                dx = np.zeros(6)
                dx[i] = h
                ep = f.whitenedError(_to_values({**pt, k: _world_retract(pt[k], dx)}, p.kinds))
                em = f.whitenedError(_to_values({**pt, k: _world_retract(pt[k], -dx)}, p.kinds))
                num[:, i] = (ep - em) / (2 * h)
            np.testing.assert_allclose(H_world, num, rtol=1e-5, atol=1e-5 * np.abs(num).max())
        c += d


def test_nullspace_vectors_consistent_between_charts():
    """n_world = [w; R v] of n_gtsam at every pose, and J_world n_world = J_gtsam n_gtsam."""
    p = problem("vins")
    pt = p.state_point("batch")
    Ng = analytic_nullspace(pt, p.kinds, p.key_dims, p.ordering, "gtsam", ("translation", "yaw"))
    Nw = analytic_nullspace(pt, p.kinds, p.key_dims, p.ordering, "world", ("translation", "yaw"))
    off = 0
    for k in p.ordering:
        d = p.key_dims[k]
        for name in Ng:
            g, w = Ng[name][off:off + d], Nw[name][off:off + d]
            if p.kinds[k] == "pose":
                np.testing.assert_allclose(pose_tangent_to_world(g, pt[k][:3, :3]), w, atol=1e-12)
                np.testing.assert_allclose(pose_tangent_to_gtsam(w, pt[k][:3, :3]), g, atol=1e-12)
            else:
                np.testing.assert_allclose(g, w)
        off += d
    Jg, Jw = p.jacobian("batch", "gtsam"), p.jacobian("batch", "world")
    n = np.hstack(list(Ng.values()))
    m = np.hstack(list(Nw.values()))
    np.testing.assert_allclose(Jw @ m, Jg @ n, atol=1e-9 * np.abs(Jg).max())


def test_numerical_rank_known_spectrum_and_gap():
    rng = np.random.default_rng(0)
    U, _ = np.linalg.qr(rng.normal(size=(40, 12)))
    V, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    s = np.array([1e3, 500, 200, 80, 40, 10, 5, 2, 1e-3, 0, 0, 0])
    J = (U * s) @ V.T
    r = numerical_rank(J, rtol=1e-9)
    assert r.rank == 9 and r.nullity == 3 and r.gap > 1e6
    r = numerical_rank(J, rtol=1e-5)                  # 1e-3 / 1e3 = 1e-6 now counts as null
    assert r.rank == 8
    assert np.linalg.matrix_rank(J, tol=1e-5 * s[0]) == 8
    rep = nullspace_report(J, {"null": V[:, 9:], "one": V[:, 0]}, rtol=1e-9)
    assert rep.in_nullspace == {"null": 3, "one": 0} and rep.relative_residuals["null"] < 1e-12
    assert rep.relative_residuals["one"] == pytest.approx(1.0)


def test_stack_jacobian_block_layouts_agree():
    rng = np.random.default_rng(1)
    dims = {10: 6, 20: 3, 30: 3}
    ordering = [20, 10, 30]
    keys = np.array([[10, 20], [10, 30]])
    H = [rng.normal(size=(2, 2, 6)), rng.normal(size=(2, 2, 3))]
    J1 = stack_jacobian([(keys, H)], dims, ordering)
    J2 = stack_jacobian([{10: H[0][0], 20: H[1][0]}, {10: H[0][1], 30: H[1][1]}], dims, ordering)
    np.testing.assert_array_equal(J1, J2)
    np.testing.assert_array_equal(J1[:2, 3:9], H[0][0])
    np.testing.assert_array_equal(J1[2:, 9:], H[1][1])
    with pytest.raises(KeyError, match="not in the ordering"):
        stack_jacobian([{99: np.zeros((2, 3))}], {99: 3, **dims}, ordering)
