"""Multiple-hypothesis core (torchsil.runtime.hypotheses) against brute-force references: nearest examples by a
full sort, the KDE unary (also weighted) and the transition costs by loops, the pair-state Viterbi by enumerating
every path, the beam search against the Viterbi it must equal with a wide beam, the tables' fast paths, copy
penalty and stored format; and a torch-free import."""
from __future__ import annotations

import itertools
import math
import subprocess
import sys

import numpy as np
import pytest

from torchsil.runtime.hypotheses import (BeamSource, HypothesisTables, apply_mirror, beam_search, frame_candidates,
                                         kde_unary, nearest_examples, transition_cost, transition_costs,
                                         viterbi_second_order)

RNG = np.random.default_rng


def _predict(A, B):
    """A linear second-order model in the form of paper eq. 2, batched."""
    def f(x1, x2):
        u = 2 * x1 - x2
        return u + u @ A.T + x1 @ B.T
    return f


def _model(m, seed):
    r = RNG(seed)
    return _predict(-0.2 * np.eye(m) + 0.05 * r.standard_normal((m, m)), 0.05 * r.standard_normal((m, m)))


def test_nearest_examples_matches_sort():
    r = RNG(0)
    dist = r.integers(0, 6, size=(30, 12)).astype(float)  # many ties
    for k in (1, 4, 12):
        got = nearest_examples(dist, k)
        for t in range(30):
            ref = sorted(range(12), key=lambda n: (dist[t, n], n))[:k]
            assert got[t].tolist() == ref


def test_apply_mirror_and_candidates():
    r = RNG(1)
    x = r.standard_normal((5, 4))
    perm, sign = np.array([0, 1, 3, 2]), np.array([1.0, -1.0, -1.0, -1.0])  # swapped columns share a sign
    y = apply_mirror(x, perm, sign)
    for b in range(5):
        for i in range(4):
            assert y[b, i] == sign[i] * x[b, perm[i]]
    np.testing.assert_array_equal(apply_mirror(y, perm, sign), x)  # an involution
    z = r.standard_normal((5, 3))
    X, Z = frame_candidates(np.array([4, 1]), x, z, mirror=(perm, sign))
    np.testing.assert_array_equal(X, np.stack([x[4], x[1], y[4], y[1]]))
    np.testing.assert_array_equal(Z, np.stack([z[4], z[1], z[4], z[1]]))
    named = frame_candidates(np.array([4, 1]), x, z, mirror=(perm, sign))  # a named result, unpackable as (X, Z)
    assert named.x is named[0] and named.z is named[1]


def test_kde_unary_matches_loop():
    r = RNG(2)
    P, d, m = 7, 5, 3
    zs, xs = r.standard_normal((P, d)), 3 * r.standard_normal((P, m))
    z, x = r.standard_normal(d), 3 * r.standard_normal((4, m))
    var_z, prec = 0.7, np.array([0.5, 2.0, 0.1])
    got = kde_unary(z, x, zs, xs, var_z, prec)
    for b in range(4):
        s = 0.0
        for n in range(P):
            e = sum((z[i] - zs[n, i]) ** 2 for i in range(d)) / (2 * var_z)
            e += 0.5 * sum(prec[i] * (x[b, i] - xs[n, i]) ** 2 for i in range(m))
            s += math.exp(-e)
        assert got[b] == pytest.approx(-math.log(s), rel=1e-10, abs=1e-10)
    far = kde_unary(z, x + 1e3, zs, xs, var_z, prec)  # no underflow: the log-sum-exp is shifted
    assert np.isfinite(far).all() and (far > got).all()


def test_weighted_kde_unary_matches_loop():
    r = np.random.default_rng(0)
    P, d, m = 6, 4, 3
    zs, xs = r.standard_normal((P, d)), 3 * r.standard_normal((P, m))
    z, x = r.standard_normal(d), 3 * r.standard_normal((5, m))
    var_z, prec, logw = 0.6, np.array([0.5, 2.0, 0.1]), -r.random(P) * 4
    got = kde_unary(z, x, zs, xs, var_z, prec, logw)
    for b in range(5):
        s = 0.0
        for n in range(P):
            e = sum((z[i] - zs[n, i]) ** 2 for i in range(d)) / (2 * var_z)
            e += 0.5 * sum(prec[i] * (x[b, i] - xs[n, i]) ** 2 for i in range(m))
            s += math.exp(logw[n] - e)
        assert got[b] == pytest.approx(-math.log(s), rel=1e-10, abs=1e-10)
    np.testing.assert_array_equal(kde_unary(z, x, zs, xs, var_z, prec, np.zeros(P)),
                                  kde_unary(z, x, zs, xs, var_z, prec))
    with pytest.raises(ValueError, match="'log_weight'"):
        kde_unary(z, x, zs, xs, var_z, prec, np.zeros(P + 1))


def test_transition_costs_match_loop():
    r = RNG(3)
    m = 4
    f = _model(m, 3)
    x2, x1, x0 = r.standard_normal((3, m)), r.standard_normal((2, m)), r.standard_normal((5, m))
    prec = np.array([1.0, 0.5, 2.0, 0.0])
    got = transition_costs(f, x2, x1, x0, prec)
    assert got.shape == (3, 2, 5)
    for i, j, k in itertools.product(range(3), range(2), range(5)):
        res = x0[k] - f(x1[j][None], x2[i][None])[0]
        assert got[i, j, k] == pytest.approx(0.5 * float((prec * res ** 2).sum()), rel=1e-9, abs=1e-12)
        assert transition_cost(f, x2[i][None], x1[j][None], x0[k][None], prec)[0] == pytest.approx(got[i, j, k])


def _brute_force(unary, V):
    best = (math.inf, None)
    for path in itertools.product(*[range(len(u)) for u in unary]):
        c = sum(unary[t][k] for t, k in enumerate(path))
        c += sum(V[t][path[t - 2], path[t - 1], path[t]] for t in range(2, len(path)))
        if c < best[0]:
            best = (c, path)
    return best


@pytest.mark.parametrize("T", [1, 2, 3, 6])
def test_viterbi_matches_enumeration(T):
    r = RNG(10 + T)
    Ks = r.integers(1, 4, size=T)
    unary = [r.random(k) * 3 for k in Ks]
    V = {t: r.random((Ks[t - 2], Ks[t - 1], Ks[t])) * 3 for t in range(2, T)}
    path, cost = viterbi_second_order(unary, lambda t: V[t])
    assert viterbi_second_order(unary, lambda t: V[t]).cost == cost
    ref_cost, ref_path = _brute_force(unary, V)
    assert cost == pytest.approx(ref_cost, rel=1e-12)
    assert tuple(path.tolist()) == ref_path


def _scene(T=12, K=3, m=3, seed=4):
    r = RNG(seed)
    f = _model(m, seed)
    C = [r.standard_normal((K, m)) * 2 for _ in range(T)]
    U = [r.random(K) * 2 for _ in range(T)]
    prec = np.full(m, 0.8)
    return f, C, U, prec


def test_beam_with_wide_beam_is_viterbi():
    f, C, U, prec = _scene()
    T, K = len(C), C[0].shape[0]
    path, cost = viterbi_second_order(U, lambda t: transition_costs(f, C[t - 2], C[t - 1], C[t], prec))
    res = beam_search(T, lambda t: C[t], lambda t, x: _lookup(U[t], C[t], x), f, prec, beam=K * K, lag=T)
    assert res.cost == pytest.approx(cost, rel=1e-10)
    assert res.source.tolist() == path.tolist()
    np.testing.assert_array_equal(res.x, np.stack([C[t][k] for t, k in enumerate(path)]))


def _lookup(u, C, x):
    """The unary of candidate rows (each x row is one of C's)."""
    idx = [int(np.nonzero((C == row).all(1))[0][0]) for row in x]
    return u[idx]


def test_narrow_beam_and_lag():
    f, C, U, prec = _scene(T=15, K=4, seed=5)
    T = len(C)
    _, best = viterbi_second_order(U, lambda t: transition_costs(f, C[t - 2], C[t - 1], C[t], prec))
    for beam, lag in ((1, 0), (2, 3), (4, 15)):
        res = beam_search(T, lambda t: C[t], lambda t, x: _lookup(U[t], C[t], x), f, prec, beam=beam, lag=lag)
        assert res.cost >= best - 1e-9
        assert res.x.shape == (T, 3) and (res.source >= 0).all()
    # lag 0 with a beam of 1 is the greedy path: each frame the cheapest continuation
    res = beam_search(T, lambda t: C[t], lambda t, x: _lookup(U[t], C[t], x), f, prec, beam=1, lag=0)
    g = [int(np.argmin(U[0]))]
    g.append(int(np.argmin(U[1])))
    for t in range(2, T):
        v = transition_costs(f, C[t - 2][g[-2]][None], C[t - 1][g[-1]][None], C[t], prec)[0, 0]
        g.append(int(np.argmin(U[t] + v)))
    assert res.source.tolist() == g


def test_beam_step_init_and_empty():
    m, T = 2, 10
    f = _predict(np.zeros((m, m)), np.zeros((m, m)))  # constant velocity
    truth = np.stack([np.arange(T, dtype=float), np.zeros(T)], 1)
    z = truth.copy()  # the "descriptor" is the pose itself
    empty = np.zeros(T, dtype=bool)
    empty[6] = True

    def step(x1, x2, zz, e):  # a perfect tracker step: returns the observation
        return zz.copy(), np.ones((len(zz), 1))

    wrong = [np.array([[0.0, 5.0 + t]]) for t in range(T)]  # one misleading candidate per frame
    res = beam_search(T, lambda t: wrong[t], lambda t, x: ((x - z[t]) ** 2).sum(1), f, np.ones(m), beam=3, lag=2,
                      step=step, z=z, empty=empty, init=truth[:2])
    np.testing.assert_allclose(res.x, truth, atol=1e-12)
    assert res.source[:2].tolist() == [BeamSource.INIT] * 2 and res.source[6] == BeamSource.COAST
    assert res.source[2] == BeamSource.STEP
    assert [int(s) for s in BeamSource] == [-1, -2, -3]  # the values BeamResult.source (and track_offline) hold


def test_exception():
    with pytest.raises(ValueError, match="'k'"):
        nearest_examples(np.zeros((2, 3)), 4)
    with pytest.raises(ValueError, match="'unary'"):
        viterbi_second_order([], lambda t: None)
    with pytest.raises(ValueError, match="transition"):
        viterbi_second_order([np.zeros(2)] * 3, lambda t: np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="'perm'"):
        apply_mirror(np.zeros((2, 3)), np.array([0, 1, 3]), np.ones(3))
    with pytest.raises(ValueError, match="'var_z'"):
        kde_unary(np.zeros(2), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), 0.0, np.ones(2))
    with pytest.raises(ValueError, match="'z'"):
        beam_search(3, lambda t: np.zeros((1, 2)), lambda t, x: np.zeros(len(x)), _model(2, 0), np.ones(2),
                    step=lambda *a: a)


def test_torch_free_import():
    code = ("import sys, torchsil.runtime.hypotheses; "
            "assert 'torch' not in sys.modules, sorted(k for k in sys.modules if k.startswith('torch'))")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_beam_of_one_with_the_step_is_the_tracker(tracker, observations, scene):
    """No candidates, one hypothesis, the torch tracker's step: the beam reduces to the single closed-loop track
    (coasting on the empty frames), so the multiple-hypothesis search contains the current tracker as a case."""
    import torch

    z, empty = observations
    x_true = scene["x_true"]
    with torch.no_grad():
        ref = tracker.track_observations(z, empty, x_true[:2], reinit=False).x.double().numpy()

    def predict(x1, x2):  # the tracker coasts on its prediction, projected onto the heading circle
        x = torch.from_numpy(x1).float()
        with torch.no_grad():
            xh = tracker._on_heading_circle(tracker.dynamics(x, torch.from_numpy(x2).float()))
        return xh.double().numpy()

    def step(x1, x2, zz, e):
        with torch.no_grad():
            x, a = tracker.step(torch.from_numpy(x1).float(), torch.from_numpy(x2).float(),
                                torch.from_numpy(zz).float(), torch.from_numpy(e))
        return x.double().numpy(), a.double().numpy()

    m = tracker.pose_dim
    T = z.shape[0]
    res = beam_search(T, lambda t: np.zeros((0, m)), lambda t, x: np.zeros(len(x)), predict, np.ones(m), beam=1,
                      lag=0, step=step, z=z.double().numpy(), empty=empty.numpy(), init=x_true[:2].double().numpy())
    np.testing.assert_allclose(res.x, ref, atol=1e-4, rtol=1e-5)
    assert (res.source[list(np.nonzero(empty.numpy())[0])] == BeamSource.COAST).all()


def test_tables_fast_paths_match_the_references():
    """HypothesisTables.predict / candidates / transition_costs (the per-frame paths of the modes) against the
    eq.-2 formula, frame_candidates and transition_costs over an explicit predict."""
    rng = np.random.default_rng(3)
    N, d, m = 50, 7, 5
    A, B = 0.1 * rng.standard_normal((m, m)), 0.1 * rng.standard_normal((m, m))
    perm = rng.permutation(m)
    sign = rng.choice([-1.0, 1.0], m)
    tables = HypothesisTables(z=rng.random((N, d)).astype(np.float32), x=(40 * rng.standard_normal((N, m))).astype(
        np.float32), perm=perm, sign=sign, var_z=0.1, prec_x=rng.random(m), prec_d=rng.random(m) + 0.1, A=A, B=B)

    def f(x1, x2):  # paper eq. 2: x̂ = (I + A)(2 x1 − x2) + B x1
        return (2 * x1 - x2) @ (np.eye(m) + A).T + x1 @ B.T
    x1, x2 = rng.standard_normal((9, m)), rng.standard_normal((9, m))
    np.testing.assert_allclose(tables.predict(x1, x2), f(x1, x2), rtol=1e-12, atol=1e-12)
    idx = rng.integers(0, N, 6)
    X, Z = tables.candidates(idx)
    Xr, Zr = frame_candidates(idx, tables.x, tables.z, (perm, sign))
    np.testing.assert_array_equal(X, Xr)
    np.testing.assert_array_equal(Z, Zr)
    C = [40 * rng.standard_normal((k, m)) for k in (4, 6, 3)]
    want = transition_costs(f, C[0], C[1], C[2], tables.prec_d)
    got = tables.transition_costs(C[0], C[1], C[2])
    assert got.shape == (4, 6, 3)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-7)


def test_tables_copy_penalty_and_round_trip():  # (the calibration half of this test: test_calibration.py)
    from tests.runtime.test_calibration import _mirror_problem
    tables, zv, xv = _mirror_problem(True)
    kw = {k: getattr(tables, k) for k in ("z", "x", "perm", "sign", "var_z", "prec_x", "prec_d", "A", "B")}
    plain = HypothesisTables(**kw, mirror_candidates=False)
    np.testing.assert_array_equal(plain.candidate_log_weights(3), np.zeros(3))
    weighted = HypothesisTables(**kw, copy_penalty=2.5)
    np.testing.assert_array_equal(weighted.candidate_log_weights(2), [0.0, 0.0, -2.5, -2.5])
    back = HypothesisTables.from_arrays(weighted.arrays())
    assert back.copy_penalty == 2.5
    old = {k: v for k, v in weighted.arrays().items() if k != "copy_penalty"}  # a file from before the penalty
    assert HypothesisTables.from_arrays(old).copy_penalty == 0.0
    for bad in (-1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="'copy_penalty'"):
            HypothesisTables(**kw, copy_penalty=bad)


def test_tables_stored_format():
    """The arrays model.pt and the ONNX export store: these names, dtypes and shapes (a change breaks old files)."""
    from tests.runtime.test_calibration import _mirror_problem
    tables, _, _ = _mirror_problem(False)
    arrays = HypothesisTables(**{k: getattr(tables, k) for k in ("z", "x", "perm", "sign", "var_z", "prec_x",
                                                                  "prec_d", "A", "B")}, copy_penalty=1.5).arrays()
    want = {"z": ("float32", 2), "x": ("float32", 2), "perm": ("int64", 1), "sign": ("float32", 1),
            "var_z": ("float64", 0), "prec_x": ("float64", 1), "prec_d": ("float64", 1), "A": ("float64", 2),
            "B": ("float64", 2), "mirror_candidates": ("bool", 0), "copy_penalty": ("float64", 0)}
    assert {k: (str(v.dtype), v.ndim) for k, v in arrays.items()} == want
    assert list(arrays) == list(want)
