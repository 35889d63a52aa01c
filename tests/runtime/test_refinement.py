"""The offline path's continuous refinement (torchsil.runtime.refinement): the banded smoother against a dense
solve, the majorise-minimise iteration never raising the offline cost (also with the copies' prior weights), held
frames, and track_offline's use (with a copy penalty too)."""
from __future__ import annotations

import numpy as np
import pytest

from torchsil.runtime.hypotheses import HypothesisTables, kde_unary, nearest_examples, squared_distances
from torchsil.runtime.refinement import _SmootherFactor, path_cost, refine_path, smoother_blocks
from torchsil.runtime.sequence import track_offline


def _tables(m=4, N=60, d=5, seed=0):
    rng = np.random.default_rng(seed)
    A, B = 0.05 * rng.standard_normal((m, m)), 0.05 * rng.standard_normal((m, m))
    return HypothesisTables(z=rng.random((N, d)).astype(np.float32),
                            x=(10 * rng.standard_normal((N, m))).astype(np.float32), perm=np.arange(m),
                            sign=np.ones(m), var_z=0.02, prec_x=rng.random(m) + 0.05, prec_d=rng.random(m) + 0.2,
                            A=A, B=B), rng


def _dense_hessian(tables, P):
    """H = diag(P) + Dᵀ diag(π_d) D with (D x)_t = x_t − f(x_{t-1}, x_{t-2}), assembled entry by entry."""
    T, m = P.shape
    IA = np.eye(m) + tables.A
    a = [np.eye(m), -(2 * IA + tables.B), IA]
    Dm = np.zeros(((T - 2) * m, T * m))
    for t in range(2, T):
        for i in range(3):
            Dm[(t - 2) * m:(t - 1) * m, (t - i) * m:(t - i + 1) * m] = a[i]
    return np.diag(P.reshape(-1)) + Dm.T @ np.diag(np.tile(tables.prec_d, T - 2)) @ Dm


def test_smoother_blocks_are_the_dense_hessian():
    tables, rng = _tables()
    T, m = 9, 4
    P = rng.random((T, m))
    H = _dense_hessian(tables, P)
    D, E1, E2 = smoother_blocks(tables, P)
    for t in range(T):
        np.testing.assert_allclose(D[t], H[t * m:(t + 1) * m, t * m:(t + 1) * m], atol=1e-12)
    for t in range(T - 1):
        np.testing.assert_allclose(E1[t], H[(t + 1) * m:(t + 2) * m, t * m:(t + 1) * m], atol=1e-12)
    for t in range(T - 2):
        np.testing.assert_allclose(E2[t], H[(t + 2) * m:(t + 3) * m, t * m:(t + 1) * m], atol=1e-12)
    assert np.abs(H[3 * m:, :m]).max() == 0.0  # pentadiagonal in blocks


@pytest.mark.parametrize("held", [[], [0, 1], [0, 4, 8]])
def test_banded_solve_matches_a_dense_solve(held):
    tables, rng = _tables(seed=1)
    T, m = 9, 4
    free = np.ones(T, bool)
    free[held] = False
    P = np.where(free[:, None], rng.random((T, m)) + 0.1, 0.0)
    rhs, given = rng.standard_normal((T, m)), rng.standard_normal((T, m))
    got = _SmootherFactor(smoother_blocks(tables, P), free).solve(rhs, given)
    H = _dense_hessian(tables, P)
    f = np.repeat(free, m)
    want = given.reshape(-1).copy()
    want[f] = np.linalg.solve(H[np.ix_(f, f)], rhs.reshape(-1)[f] - H[np.ix_(f, ~f)] @ given.reshape(-1)[~f])
    np.testing.assert_allclose(got, want.reshape(T, m), rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(got[~free], given[~free])


def _scene(seed=2, T=15, K=6):
    tables, rng = _tables(seed=seed)
    m, d = tables.x.shape[1], tables.z.shape[1]
    cand_x = [10 * rng.standard_normal((K, m)) for _ in range(T)]
    cand_z = [rng.random((K, d)) for _ in range(T)]
    z = rng.random((T, d))
    X0 = np.stack([c[0] for c in cand_x])
    return tables, z, X0, cand_x, cand_z


def test_refinement_never_raises_the_cost():
    tables, z, X0, cx, cz = _scene()
    free = np.ones(len(z), bool)
    costs = [path_cost(tables, z, X0, cx, cz, free)]
    X = X0
    for _ in range(8):  # one MM step at a time, from the previous result
        X = refine_path(tables, z, X, cx, cz, iterations=1, heading_circle=False)
        costs.append(path_cost(tables, z, X, cx, cz, free))
    assert all(b <= a + 1e-9 * abs(a) for a, b in zip(costs, costs[1:])), costs
    assert costs[-1] < costs[0] - 1.0  # and it does move: this start is far from optimal
    np.testing.assert_allclose(refine_path(tables, z, X0, cx, cz, iterations=8, heading_circle=False), X, atol=1e-9)


def test_path_cost_is_the_offline_cost():
    tables, z, X0, cx, cz = _scene(seed=3, T=6)
    free = np.ones(6, bool)
    u = sum(kde_unary(z[t], X0[t:t + 1], cz[t], cx[t], tables.var_z, tables.prec_x)[0] for t in range(6))
    v = 0.0
    for t in range(2, 6):
        r = X0[t] - tables.predict(X0[t - 1:t], X0[t - 2:t - 1])[0]
        v += 0.5 * float((tables.prec_d * r * r).sum())
    assert path_cost(tables, z, X0, cx, cz, free) == pytest.approx(u + v, rel=1e-12)


def test_held_frames_zero_iterations_and_the_heading_circle():
    tables, z, X0, cx, cz = _scene(seed=4)
    free = np.ones(len(z), bool)
    free[:2] = False
    X = refine_path(tables, z, X0, cx, cz, free, iterations=5)
    np.testing.assert_array_equal(X[:2], X0[:2])
    assert not np.allclose(X[2:], X0[2:])
    np.testing.assert_allclose(np.linalg.norm(X[:, :2], axis=1), np.linalg.norm(X0[:, :2], axis=1), rtol=1e-12)
    np.testing.assert_array_equal(refine_path(tables, z, X0, cx, cz, iterations=0), X0)
    with pytest.raises(ValueError, match="'cand_x' and 'cand_z'"):
        refine_path(tables, z, X0, cx[:-1], cz, iterations=1)
    with pytest.raises(ValueError, match="'iterations'"):
        refine_path(tables, z, X0, cx, cz, iterations=-1)
    with pytest.raises(ValueError, match="'z'"):
        refine_path(tables, z[:-1], X0, cx, cz)


def test_track_offline_refines_its_path_and_keeps_a_pinned_start():
    """On the modes' known-path problem: refining stays on the true branch, lowers the offline cost of the Viterbi
    path, and leaves the pinned first two poses; refine=0 is the Viterbi path itself."""
    from tests.runtime.test_modes import _problem
    tables, z, x = _problem()
    empty = np.zeros(len(z), bool)
    plain, _ = track_offline(tables, z, empty, np.zeros_like(x), x[:2], hypotheses=5, refine=0)
    refined, _ = track_offline(tables, z, empty, np.zeros_like(x), x[:2], hypotheses=5, refine=10)
    np.testing.assert_array_equal(refined[:2], x[:2])
    assert np.abs(refined - x).max() < 0.05  # near the true path, not its mirror (x[1] reaches ±0.87)
    X, Z = zip(*[tables.candidates(i) for i in nearest_examples(squared_distances(z, tables.z), 5)])
    free = np.ones(len(z), bool)
    free[:2] = False
    assert path_cost(tables, z, refined, X, Z, free) <= path_cost(tables, z, plain, X, Z, free) + 1e-9
    with pytest.raises(ValueError, match="'refine'"):
        track_offline(tables, z, empty, np.zeros_like(x), x[:2], hypotheses=5, refine=-1)


def test_weighted_refinement_never_raises_its_cost_and_the_offline_mode_uses_it():
    from tests.runtime.test_calibration import _mirror_problem
    tables, zv, xv = _mirror_problem(True, seed=1)
    kw = {k: getattr(tables, k) for k in ("z", "x", "perm", "sign", "var_z", "prec_x", "prec_d", "A", "B")}
    tables = HypothesisTables(**kw, copy_penalty=3.0)
    T = 12
    z = zv[:T]
    idx = nearest_examples(squared_distances(z, tables.z), 4)
    cx, cz = zip(*[tables.candidates(i) for i in idx])
    cw = [tables.candidate_log_weights(4)] * T
    free = np.ones(T, bool)
    X = np.stack([c[0] for c in cx])
    costs = [path_cost(tables, z, X, cx, cz, free, cw)]
    for _ in range(5):
        X = refine_path(tables, z, X, cx, cz, iterations=1, heading_circle=False, cand_w=cw)
        costs.append(path_cost(tables, z, X, cx, cz, free, cw))
    assert all(b <= a + 1e-9 * abs(a) for a, b in zip(costs, costs[1:])), costs
    assert path_cost(tables, z, X, cx, cz, free, cw) != path_cost(tables, z, X, cx, cz, free)  # the weights count
    with pytest.raises(ValueError, match="'cand_w'"):
        refine_path(tables, z, X, cx, cz, cand_w=cw[:-1])
    # the offline mode on a walk along the h = -1 branch: without a penalty the copies of the h = -1 examples vote
    # for h = +1 as strongly as those examples vote for h = -1 (a tie); with it the rendered branch wins everywhere
    a = np.linspace(-0.8, 0.8, T)
    zb = np.stack([a, -0.05 * np.ones(T), np.cos(3 * a)], 1)
    empty = np.zeros(T, bool)
    tied = HypothesisTables(**kw)
    gap = []
    for t, i in enumerate(nearest_examples(squared_distances(zb, tied.z), 4)):
        X, Z = tied.candidates(i)
        u = kde_unary(zb[t], X, Z, X, tied.var_z, tied.prec_x)
        gap.append(float(u[X[:, 0] > 0].min() - u[X[:, 0] < 0].min()))
    x1, _ = track_offline(tables, zb, empty, np.zeros((T, 2)), hypotheses=4, refine=0)
    assert (x1[:, 0] < 0).all()
    assert max(abs(g) for g in gap) < 0.5  # the tie the penalty breaks
