"""The bridge RVM trainer (paper fig. 4) against dense references and its own invariants."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.learning.bridge import fit_bridge


def _problem(N=200, P=40, M=3, support=(3, 17, 29), noise=0.01, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    Phi = torch.randn(N, P, generator=g, dtype=torch.float64)
    W = torch.zeros(P, M, dtype=torch.float64)
    W[list(support)] = 1.0 + torch.rand(len(support), M, generator=g, dtype=torch.float64)
    Y = Phi @ W + noise * torch.randn(N, M, generator=g, dtype=torch.float64)
    return Phi.to(dtype), Y.to(dtype), W.to(dtype)


def _reference_bridge(Phi, Y, nu, ridge, n_iter, prune_tol):
    """Slow, obviously-correct fig. 4: dense (G + diag(lam)) solves by torch.linalg.solve, one column at a time
    checked for pruning in a Python loop."""
    F, T = Phi.double(), Y.double()
    G = F.T @ F
    active = list(range(F.shape[1]))
    lam = [ridge * float(G[j, j]) for j in active]
    W = torch.linalg.solve(G + torch.diag(torch.tensor(lam, dtype=torch.float64)), F.T @ T)
    for it in range(n_iter + 1):
        norms = [float(W[i].norm()) for i in range(len(active))]
        top = max(norms)
        keep_pos = [i for i, v in enumerate(norms) if v >= prune_tol * top and v > 0]
        active = [active[i] for i in keep_pos]
        W = W[keep_pos]
        if it == n_iter:
            break
        lam = [nu / (2.0 * float(W[i].norm()) ** 2) for i in range(len(active))]
        Ga = G[active][:, active]
        W = torch.linalg.solve(Ga + torch.diag(torch.tensor(lam, dtype=torch.float64)), F[:, active].T @ T)
    return torch.tensor(active), W


def test_smoke(device, dtype):
    Phi, Y, _ = _problem(dtype=dtype)
    res = fit_bridge(Phi.to(device), Y.to(device), nu=0.05)
    assert res.keep.dtype == torch.long and res.keep.device.type == device.type
    assert res.weights.shape == (res.keep.numel(), 3) and res.weights.dtype == dtype
    assert res.history[0]["iteration"] == 0 and len(res.history) == res.n_iter + 1


def test_exception():
    Phi, Y, _ = _problem()
    with pytest.raises(ValueError, match="'Y'"):
        fit_bridge(Phi, Y[:-1], nu=1.0)
    with pytest.raises(ValueError, match="'nu'"):
        fit_bridge(Phi, Y, nu=-1.0)
    with pytest.raises(ValueError, match="'ridge'"):
        fit_bridge(Phi, Y, nu=1.0, ridge=0.0)
    with pytest.raises(ValueError, match="'solver'"):
        fit_bridge(Phi, Y, nu=1.0, solver="qr")
    with pytest.raises(TypeError, match="'always_keep'"):
        fit_bridge(Phi, Y, nu=1.0, always_keep=torch.zeros(40))
    with pytest.raises(ValueError, match="finite"):
        fit_bridge(Phi, Y * float("nan"), nu=1.0)


def test_matches_slow_reference():
    Phi, Y, _ = _problem(noise=0.2, seed=1)
    for n_iter in (0, 1, 3, 8):
        res = fit_bridge(Phi, Y, nu=2.0, max_iter=n_iter, tol=0.0)
        keep, W = _reference_bridge(Phi, Y, 2.0, 1e-3, n_iter, 1e-4)
        assert res.keep.tolist() == keep.tolist()
        torch.testing.assert_close(res.weights, W, atol=1e-9, rtol=1e-7)


def test_nu_zero_is_the_dense_ridge_solution():
    Phi, Y, _ = _problem(noise=0.3)
    res = fit_bridge(Phi, Y, nu=0.0, ridge=0.1)
    G = Phi.T @ Phi
    W = torch.linalg.solve(G + 0.1 * torch.diag(G.diagonal()), Phi.T @ Y)
    assert res.keep.tolist() == list(range(40)) and res.n_iter == 0 and res.converged
    torch.testing.assert_close(res.weights, W)
    # nu -> 0 (and a vanishing ridge): the bridges vanish and the fit tends to ordinary least squares
    tiny = fit_bridge(Phi, Y, nu=1e-9, ridge=1e-12, max_iter=5)
    ols = torch.linalg.lstsq(Phi, Y).solution
    assert tiny.keep.numel() == 40
    torch.testing.assert_close(tiny.weights, ols, atol=1e-7, rtol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_recovers_known_sparse_support(seed):
    """Y built from 3 of 40 columns (+ noise): exactly those 3 survive, with the true weights."""
    g = torch.Generator().manual_seed(100 + seed)
    support = sorted(torch.randperm(40, generator=g)[:3].tolist())
    Phi, Y, W = _problem(support=support, noise=0.05, seed=seed)
    res = fit_bridge(Phi, Y, nu=0.06)  # 2 sigma^2 M = 0.015, times 4
    assert res.keep.tolist() == support
    assert res.converged
    torch.testing.assert_close(res.weights, W[support], atol=0.02, rtol=0)


def test_objective_non_increasing_and_pruning_monotone():
    Phi, Y, _ = _problem(N=150, P=60, M=4, support=(1, 5, 9, 33, 50), noise=0.5, seed=7)
    res = fit_bridge(Phi, Y, nu=5.0, max_iter=40, tol=0.0)
    h = res.history
    assert any(b["n_kept"] < a["n_kept"] for a, b in zip(h, h[1:]))  # pruning happened along the way
    for prev, cur in zip(h, h[1:]):
        # each step is a majorise-minimise step: it never raises E over its own columns
        assert cur["objective"] <= cur["objective_start"] + 1e-9 * abs(cur["objective_start"])
        assert cur["n_kept"] <= prev["n_kept"]  # pruning is monotone
    # where a solve pruned nothing, the next one starts from its E, so E is non-increasing along the run
    for a, b, c in zip(h, h[1:], h[2:]):
        if b["n_kept"] == a["n_kept"]:
            assert c["objective_start"] == pytest.approx(b["objective"], rel=1e-9, abs=1e-9)
            assert c["objective"] <= b["objective"] + 1e-9 * abs(b["objective"])
    # the kept sets are nested: runs stopped after more iterations keep subsets of earlier ones
    prev = set(range(60))
    for n in (0, 1, 2, 4, 8, 16):
        keep = set(fit_bridge(Phi, Y, nu=5.0, max_iter=n, tol=0.0).keep.tolist())
        assert keep <= prev
        prev = keep


def test_everything_pruned_is_valid():
    Phi, _, _ = _problem()
    Y0 = torch.zeros(200, 2, dtype=torch.float64)
    res = fit_bridge(Phi, Y0, nu=1.0)
    assert res.keep.numel() == 0 and res.weights.shape == (0, 2) and res.converged
    g = torch.Generator().manual_seed(3)
    noise = 0.1 * torch.randn(200, 2, generator=g, dtype=torch.float64)
    res = fit_bridge(Phi, noise, nu=1e6, max_iter=100)
    assert res.keep.numel() == 0 and res.weights.shape == (0, 2) and res.converged
    # with always-kept columns, those (and only those) remain
    keep = torch.zeros(40, dtype=torch.bool)
    keep[[0, 7]] = True
    res = fit_bridge(Phi, noise, nu=1e6, max_iter=100, always_keep=keep)
    assert res.keep.tolist() == [0, 7] and res.weights.shape == (2, 2)


def test_always_keep_survives_a_strong_prior():
    Phi, Y, _ = _problem(support=(3, 17, 29))
    keep = torch.zeros(40, dtype=torch.bool)
    keep[5] = True  # irrelevant, but must stay
    res = fit_bridge(Phi, Y, nu=0.1, always_keep=keep)
    assert res.keep.tolist() == [3, 5, 17, 29]
    assert res.weights[1].norm() < 0.05  # its weight is small but it is kept


def test_woodbury_matches_direct():
    """P > N: the [N, N] Woodbury form and the [P, P] direct form give the same path."""
    g = torch.Generator().manual_seed(5)
    N, P = 60, 150
    Phi = torch.rand(N, P, generator=g, dtype=torch.float64)
    Y = Phi[:, [4, 80, 120]] @ torch.randn(3, 2, generator=g, dtype=torch.float64) \
        + 0.05 * torch.randn(N, 2, generator=g, dtype=torch.float64)
    runs = {s: fit_bridge(Phi, Y, nu=0.05, max_iter=15, tol=0.0, solver=s) for s in ("direct", "woodbury", "auto")}
    assert all(h["form"] == "woodbury" for h in runs["woodbury"].history)
    forms = [h["form"] for h in runs["auto"].history]
    assert forms[0] == "woodbury" and forms[-1] == "direct"  # auto switches once columns drop below N
    for s in ("woodbury", "auto"):
        assert runs[s].keep.tolist() == runs["direct"].keep.tolist()
        torch.testing.assert_close(runs[s].weights, runs["direct"].weights, atol=1e-7, rtol=1e-6)


def test_float64_inside_input_dtype_outside():
    """float32 inputs are solved in float64: the result equals the float64 run rounded to float32 (a float32
    solve of this ill-conditioned kernel design would differ by far more)."""
    x = torch.linspace(-3, 3, 80, dtype=torch.float64)
    Phi = torch.exp(-2.0 * (x[:, None] - x[None, :]) ** 2).float()  # condition number ~1e10
    Y = torch.sin(2 * x)[:, None].float()
    r32 = fit_bridge(Phi, Y, nu=1e-3, max_iter=10)
    r64 = fit_bridge(Phi.double(), Y.double(), nu=1e-3, max_iter=10)
    assert r32.weights.dtype == torch.float32
    assert r32.keep.tolist() == r64.keep.tolist()
    torch.testing.assert_close(r32.weights, r64.weights.float(), atol=0, rtol=1e-6)


def test_progress_bar_and_history_keys(capsys):
    Phi, Y, _ = _problem()
    res = fit_bridge(Phi, Y, nu=0.05, progress=True)
    keys = {"iteration", "n_kept", "objective", "objective_start", "change", "solve", "form"}
    assert all(keys <= set(h) for h in res.history)
    assert all(h["solve"] in ("cholesky", "jitter", "lstsq") for h in res.history)
    assert math.isnan(res.history[0]["objective_start"])


def test_solver_fallbacks():
    from torchsil.learning.bridge import _spd_solve
    b = torch.tensor([[1.0], [1.0]], dtype=torch.float64)
    x, how = _spd_solve(torch.eye(2, dtype=torch.float64) * 2, b)
    assert how == "cholesky" and torch.allclose(x, b / 2)
    singular = torch.ones(2, 2, dtype=torch.float64)  # PSD, rank 1: Cholesky fails, jitter succeeds
    x, how = _spd_solve(singular, b)
    assert how == "jitter" and torch.allclose(singular @ x, b, atol=1e-6)
    indefinite = torch.tensor([[1.0, 0.0], [0.0, -1.0]], dtype=torch.float64)  # only least squares solves it
    x, how = _spd_solve(indefinite, b)
    assert how == "lstsq" and torch.allclose(indefinite @ x, b)


def test_given_gram_matches_and_is_checked():
    """A caller's Phi^T Phi gives the same fit as the one the bridge forms itself; a wrong one is refused."""
    g = torch.Generator().manual_seed(7)
    Phi = torch.randn(120, 30, generator=g, dtype=torch.float64)
    Y = Phi[:, [2, 11]] @ torch.randn(2, 3, generator=g, dtype=torch.float64)
    Y = Y + 0.05 * torch.randn(Y.shape, generator=g, dtype=torch.float64)
    own = fit_bridge(Phi, Y, 0.05)
    given = fit_bridge(Phi, Y, 0.05, gram=Phi.T @ Phi)
    assert torch.equal(own.keep, given.keep) and own.n_iter == given.n_iter
    torch.testing.assert_close(given.weights, own.weights, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="'gram'"):
        fit_bridge(Phi, Y, 0.05, gram=(Phi.T @ Phi)[:-1])
    with pytest.raises(TypeError, match="'gram' must be float64"):
        fit_bridge(Phi, Y, 0.05, gram=(Phi.T @ Phi).float())
