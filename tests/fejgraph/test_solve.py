"""The block normal equations (fejgraph.solve) against the dense system of the same factors: the step,
the reduced keys' covariance and the eliminated landmarks' covariance, with and without damping, on the
compiled (pose, point) path, the compiled dense path and the general path, with frozen keys."""
import numpy as np
import pytest

from fejgraph.solve import BlockSystem, NotPositiveDefinite, dense_columns

N_POSE, N_VEC, N_E = 4, 2, 5            # reduced: 4 poses (6), 2 three-vectors; 5 eliminated landmarks
N_R = 6 * N_POSE + 3 * N_VEC


def _problem(seed):
    """Factor groups (offsets, errors, Jacobians) and the dense Jacobian / error of all of them."""
    rng = np.random.default_rng(seed)
    groups = []
    # (pose, landmark) observations: every landmark seen by three poses, one of them sometimes frozen
    op, ol = [], []
    for le in range(N_E):
        for p in rng.permutation(N_POSE)[:3]:
            op.append(6 * p), ol.append(N_R + 3 * le)
    op, ol = np.array(op), np.array(ol)
    op[rng.random(len(op)) < 0.1] = -1
    groups.append((np.c_[op, ol], rng.normal(size=(len(op), 2)), [rng.normal(size=(len(op), 2, 6)),
                                                                   rng.normal(size=(len(op), 2, 3))]))
    # (pose, pose) relative factors: the compiled dense path
    pp = np.array([[6 * i, 6 * (i + 1)] for i in range(N_POSE - 1)])
    groups.append((pp, rng.normal(size=(len(pp), 6)), [rng.normal(size=(len(pp), 6, 6)) for _ in range(2)]))
    # (vector, landmark, pose) factors: the general path (a 3-column reduced key coupled to a landmark)
    gv = np.array([[6 * N_POSE + 3 * (i % N_VEC), N_R + 3 * (i % N_E), 6 * (i % N_POSE)] for i in range(6)])
    groups.append((gv, rng.normal(size=(len(gv), 3)), [rng.normal(size=(len(gv), 3, d)) for d in (3, 3, 6)]))
    # absolute factor on pose 0 so the gauge is fixed
    groups.append((np.array([[0]]), rng.normal(size=(1, 6)), [np.eye(6)[None] * 3.0]))
    rows_J, rows_e = [], []
    for offsets, e, H in groups:
        for n in range(len(e)):
            J = np.zeros((e.shape[1], N_R + 3 * N_E))
            for a, Ha in enumerate(H):
                if offsets[n, a] >= 0:
                    J[:, offsets[n, a]:offsets[n, a] + Ha.shape[2]] = Ha[n]
            rows_J.append(J), rows_e.append(e[n])
    return groups, np.vstack(rows_J), np.concatenate(rows_e)


def _system(groups) -> BlockSystem:
    bs = BlockSystem(N_R, N_E)
    for offsets, e, H in groups:
        bs.add_blocks(offsets, e, H)
    bs.finalize()
    return bs


@pytest.mark.parametrize("damping", [0.0, 1e-3, 0.5])
@pytest.mark.parametrize("seed", [0, 1])
def test_step_and_covariances_equal_the_dense_solution(seed, damping):
    groups, J, e = _problem(seed)
    bs = _system(groups)
    H, g = J.T @ J, J.T @ e
    assert bs.cost == pytest.approx(e @ e, rel=1e-14)
    Hd = H + damping * np.diag(np.maximum(np.diag(H), 1e-9))
    red = bs.factorize(damping)
    np.testing.assert_allclose(red.solve(), -np.linalg.solve(Hd, g), rtol=1e-9, atol=1e-11)
    if damping:
        return
    Sigma = np.linalg.inv(H)
    idx = np.array([0, 5, 7, N_R - 1])
    np.testing.assert_allclose(red.reduced_inverse_columns(idx)[idx], Sigma[np.ix_(idx, idx)], rtol=1e-9, atol=1e-12)
    for le in range(N_E):
        sl = slice(N_R + 3 * le, N_R + 3 * le + 3)
        np.testing.assert_allclose(red.landmark_covariance(le), Sigma[sl, sl], rtol=1e-8, atol=1e-12)


def test_dense_rows_equal_blocks_on_reduced_columns():
    rng = np.random.default_rng(3)
    offsets = np.array([[0, 6], [6, -1], [12, 18]])
    e, H = rng.normal(size=(3, 4)), [rng.normal(size=(3, 4, 6)) for _ in range(2)]
    a, b = BlockSystem(N_R, 0), BlockSystem(N_R, 0)
    a.add_blocks(offsets, e, H)
    b.add_dense_rows(dense_columns(offsets, [6, 6]), np.concatenate(H, axis=2), e)
    np.testing.assert_array_equal(a.S, b.S)
    np.testing.assert_array_equal(a.g_r, b.g_r)
    assert a.cost == b.cost
    cols = dense_columns(offsets, [6, 6])
    assert cols.shape == (3, 12) and np.all(cols[1, 6:] == -1) and list(cols[2, :3]) == [12, 13, 14]


def test_add_dense_on_scattered_and_contiguous_columns():
    rng = np.random.default_rng(4)
    A, e = rng.normal(size=(5, 4)), rng.normal(size=5)
    for idx in (np.array([2, 3, 4, 5]), np.array([0, 7, 8, 20])):
        bs = BlockSystem(N_R, 0)
        bs.add_dense(idx, A, e)
        Jd = np.zeros((5, N_R))
        Jd[:, idx] = A
        np.testing.assert_allclose(bs.S, Jd.T @ Jd, atol=1e-14)
        np.testing.assert_allclose(bs.g_r, Jd.T @ e, atol=1e-14)


def test_an_unobserved_landmark_and_an_indefinite_system_are_refused():
    groups, _, _ = _problem(5)
    bs = BlockSystem(N_R, N_E + 1)                        # one landmark no factor observes
    for offsets, e, H in groups:
        bs.add_blocks(offsets, e, H)
    bs.finalize()
    with pytest.raises(NotPositiveDefinite, match="landmark"):
        bs.factorize()
    free = BlockSystem(N_R, 0)                            # nothing on the reduced keys: singular
    free.finalize()
    with pytest.raises(NotPositiveDefinite):
        free.factorize()


def test_identity_damping_is_lambda_times_the_identity():
    """``identity=True``: GTSAM's ``lambda I`` instead of ``lambda max(diag(H), floor)``."""
    groups, J, e = _problem(2)
    bs = _system(groups)
    H, g = J.T @ J, J.T @ e
    for lam in (1e-4, 0.3):
        np.testing.assert_allclose(bs.factorize(lam, identity=True).solve(),
                                   -np.linalg.solve(H + lam * np.eye(len(H)), g), rtol=1e-9, atol=1e-11)
    big = 10 * np.diag(H).max()                          # a floor above every diagonal entry: lambda * floor I
    np.testing.assert_allclose(bs.factorize(0.1, floor=big).solve(), -np.linalg.solve(H + 0.1 * big * np.eye(len(H)), g),
                               rtol=1e-9, atol=1e-11)
