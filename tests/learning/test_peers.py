"""Peers (issue 10): kNN against a brute-force loop, ridge against lstsq on the augmented system, the temporal
median against a loop, the MLP on a nonlinear function, the uniform interface."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.learning.peers import (PEER_NAMES, KNNPeer, fit_knn, fit_mlp, fit_peers, fit_ridge, ridge_solve,
                                     temporal_median)


def _pairs(n: int, d: int, m: int, seed: int, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(n, d, generator=g, dtype=dtype)
    x = torch.randn(n, m, generator=g, dtype=dtype) * 10
    return z, x


def _knn_loop(z_k, x_k, z, k):
    """Brute force: sort every distance, weight the k nearest by 1/d (an exact match takes all)."""
    out = torch.zeros(z.shape[0], x_k.shape[1], dtype=torch.float64)
    for t in range(z.shape[0]):
        d = [math.sqrt(float(((z[t] - z_k[n]) ** 2).sum())) for n in range(z_k.shape[0])]
        order = sorted(range(len(d)), key=lambda n: d[n])[:k]
        if d[order[0]] == 0.0:
            exact = [n for n in order if d[n] == 0.0]
            out[t] = sum(x_k[n].double() for n in exact) / len(exact)
            continue
        w = [1.0 / d[n] for n in order]
        out[t] = sum(wi * x_k[n].double() for wi, n in zip(w, order)) / sum(w)
    return out


def test_knn_matches_loop(dtype):
    z_k, x_k = _pairs(60, 4, 3, 0, dtype)
    z, _ = _pairs(9, 4, 3, 1, dtype)
    z[0] = z_k[7]  # an exact match
    peer, info = fit_knn(z_k, x_k, k=5)
    got = peer.predict(z)
    assert got.dtype == dtype and info["k"] == 5
    tol = 1e-5 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(got.double(), _knn_loop(z_k, x_k, z, 5), atol=tol, rtol=tol)
    torch.testing.assert_close(got[0], x_k[7])


def test_knn_chunks_agree():
    z_k, x_k = _pairs(50, 3, 2, 2)
    z, _ = _pairs(17, 3, 2, 3)
    a = KNNPeer(z_k, x_k, k=5, chunk=4).predict(z)
    b = KNNPeer(z_k, x_k, k=5, chunk=1000).predict(z)
    torch.testing.assert_close(a, b, atol=1e-12, rtol=1e-12)  # cdist may block its matmul differently


def _median_loop(x, w):
    T, m = x.shape
    out = torch.empty_like(x)
    h = w // 2
    for t in range(T):
        for i in range(m):
            vals = sorted(float(x[min(max(s, 0), T - 1), i]) for s in range(t - h, t + h + 1))
            out[t, i] = vals[h]
    return out


@pytest.mark.parametrize("T", [1, 2, 5, 23])
def test_temporal_median_matches_loop(T):
    x, _ = _pairs(T, 3, 1, 4)
    assert torch.equal(temporal_median(x, 5), _median_loop(x, 5))
    assert torch.equal(temporal_median(x, 1), x)


def test_knn_median_is_knn_then_median():
    z_k, x_k = _pairs(80, 4, 3, 5)
    z, _ = _pairs(20, 4, 3, 6)
    raw = fit_knn(z_k, x_k)[0].predict(z)
    med = fit_knn(z_k, x_k, median_window=5)[0]
    assert med.name == "knn_median"
    assert torch.equal(med.predict(z), _median_loop(raw, 5))


def test_ridge_matches_augmented_lstsq():
    z, x = _pairs(40, 6, 3, 7)
    x = x + 5.0
    lam = 2.5
    W, zm, xm = ridge_solve(z, x, lam)
    zc, xc = z - z.mean(0), x - x.mean(0)
    A = torch.cat([zc, math.sqrt(lam) * torch.eye(6, dtype=z.dtype)])
    rhs = torch.cat([xc, torch.zeros(6, 3, dtype=z.dtype)])
    ref = torch.linalg.lstsq(A, rhs).solution
    torch.testing.assert_close(W, ref, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(xm, x.mean(0))


def test_ridge_picks_lambda_by_validation():
    g = torch.Generator().manual_seed(8)
    W_true = torch.randn(5, 4, generator=g, dtype=torch.float64)
    z = torch.randn(200, 5, generator=g, dtype=torch.float64)
    x = z @ W_true * 20 + 0.01 * torch.randn(200, 4, generator=g, dtype=torch.float64)
    peer, info = fit_ridge(z[:150], x[:150], z[150:], x[150:])
    assert info["rho"] <= 1e-3  # a near-noiseless linear map: the smallest strengths win
    assert len(info["table"]) > 1
    torch.testing.assert_close(peer.W, W_true * 20, atol=0.05, rtol=0.01)


def test_mlp_fits_nonlinear_function():
    g = torch.Generator().manual_seed(9)
    z = torch.rand(1500, 2, generator=g) * 4 - 2
    def f(z):
        return torch.stack([40 * torch.cos(z[:, 0]), 40 * torch.sin(z[:, 0]), 20 * z[:, 0] * z[:, 1],
                            30 * torch.tanh(2 * z[:, 1])], 1)
    zv = torch.rand(300, 2, generator=g) * 4 - 2
    peer, info = fit_mlp(z, f(z), zv, f(zv), seed=0, max_epochs=60, patience=10)
    lin, _ = fit_ridge(z, f(z), zv, f(zv))
    from torchsil.mocap.pose import angle_error
    e_mlp, e_lin = angle_error(peer.predict(zv), f(zv)), angle_error(lin.predict(zv), f(zv))
    assert e_mlp < 2.0, info
    assert e_mlp < 0.2 * e_lin
    assert 1 <= info["best_epoch"] <= info["epochs"]


def test_mlp_is_seeded():
    z, x = _pairs(100, 3, 2, 10, torch.float32)
    a, _ = fit_mlp(z, x, z[:20], x[:20], seed=3, max_epochs=3)
    b, _ = fit_mlp(z, x, z[:20], x[:20], seed=3, max_epochs=3)
    assert torch.equal(a.predict(z), b.predict(z))


def test_fit_peers_interface(device, dtype):
    z, x = _pairs(120, 4, 5, 11, dtype)
    z, x = z.to(device), x.to(device)
    peers, info = fit_peers(z[:100], x[:100], z[100:], x[100:], seed=0)
    assert tuple(peers) == PEER_NAMES and set(info) == set(PEER_NAMES)
    for name, p in peers.items():
        out = p.predict(z[100:])
        assert out.shape == (20, 5) and out.dtype == dtype and out.device == z.device, name
        assert torch.isfinite(out).all()


def test_exception():
    z, x = _pairs(10, 3, 2, 12)
    with pytest.raises(ValueError, match="'x_train'"):
        fit_knn(z, x[:5])
    with pytest.raises(ValueError, match="'k'"):
        fit_knn(z, x, k=11)
    with pytest.raises(ValueError, match="'z'"):
        fit_knn(z, x)[0].predict(z[:, :2])
    with pytest.raises(ValueError, match="'names'"):
        fit_peers(z, x, z, x, names=("svm",))
    with pytest.raises(ValueError, match="'window'"):
        temporal_median(x, 4)
    with pytest.raises(TypeError, match="'z_train'"):
        fit_knn(z.long(), x)
