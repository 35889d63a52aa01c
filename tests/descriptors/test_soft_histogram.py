"""Soft histogram: a per-point loop reference, normalisation, independence of N, padding, stability."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.descriptors.soft_histogram import SoftHistogram, soft_histogram


def soft_histogram_loop(sc, centres, valid, sigma, n):
    """Slow reference: each point's distances to every centre by differences, its n nearest, Gaussian votes."""
    B, N, _ = sc.shape
    K = centres.shape[0]
    z = torch.zeros(B, K, dtype=torch.float64)
    for b in range(B):
        count = 0
        for i in range(N):
            if valid is not None and not valid[b, i]:
                continue
            count += 1
            d2 = [float(((sc[b, i].double() - centres[k].double()) ** 2).sum()) for k in range(K)]
            near = sorted(range(K), key=lambda k: d2[k])[:n]
            w = [math.exp(-(d2[k] - d2[near[0]]) / (2 * sigma ** 2)) for k in near]
            for k, wk in zip(near, w):
                z[b, k] += wk / sum(w)
        if count:
            z[b] /= count
    return z


def _data(B=3, N=40, K=12, D=6, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    sc = torch.rand(B, N, D, generator=g, dtype=torch.float64).to(dtype)
    centres = torch.rand(K, D, generator=g, dtype=torch.float64).to(dtype)
    valid = torch.rand(B, N, generator=g) > 0.25
    return sc, centres, valid


@pytest.mark.parametrize("n", [1, 3, 12])
def test_matches_loop_reference(n, dtype):
    sc, centres, valid = _data(dtype=dtype)
    valid[1] = False
    z = soft_histogram(sc, centres, valid, sigma=0.3, n_neighbours=n)
    ref = soft_histogram_loop(sc, centres, valid, 0.3, n)
    tol = 1e-12 if dtype == torch.float64 else 2e-6
    assert z.dtype == dtype and torch.allclose(z.double(), ref, atol=tol, rtol=0)
    assert (z[1] == 0).all()
    assert torch.allclose(z.sum(1)[[0, 2]], torch.ones(2, dtype=dtype))


def test_hard_assignment_with_one_neighbour():
    centres = torch.tensor([[0.0], [1.0], [2.0]])
    sc = torch.tensor([[[0.1], [0.9], [1.2], [2.5]]])
    z = soft_histogram(sc, centres, sigma=1.0, n_neighbours=1)
    assert torch.equal(z, torch.tensor([[0.25, 0.5, 0.25]]))


def test_independent_of_n():
    sc, centres, _ = _data(B=2, N=30)
    z = soft_histogram(sc, centres, sigma=0.3, n_neighbours=4)
    z2 = soft_histogram(sc.repeat(1, 3, 1), centres, sigma=0.3, n_neighbours=4)  # every point three times
    assert torch.allclose(z, z2, atol=1e-12)


def test_padding_does_not_vote():
    sc, centres, _ = _data(B=2, N=30)
    z = soft_histogram(sc, centres, sigma=0.3, n_neighbours=4)
    padded = torch.cat([sc, torch.rand(2, 7, sc.shape[2], dtype=sc.dtype)], dim=1)
    valid = torch.cat([torch.ones(2, 30, dtype=torch.bool), torch.zeros(2, 7, dtype=torch.bool)], dim=1)
    assert torch.allclose(soft_histogram(padded, centres, valid, sigma=0.3, n_neighbours=4), z, atol=1e-12)


def test_far_from_every_centre_is_stable():
    centres = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    sc = torch.tensor([[[1e3, 0.0]]])
    z = soft_histogram(sc, centres, sigma=0.01, n_neighbours=2)  # exp(-d²/2σ²) underflows for both centres
    assert torch.isfinite(z).all() and torch.allclose(z, torch.tensor([[0.0, 1.0]]))


def test_width_softens():
    centres = torch.tensor([[0.0], [1.0]])
    sc = torch.tensor([[[0.25]]])
    narrow = soft_histogram(sc, centres, sigma=0.05, n_neighbours=2)
    wide = soft_histogram(sc, centres, sigma=10.0, n_neighbours=2)
    assert narrow[0, 0] > 0.999 and abs(wide[0, 0].item() - 0.5) < 0.01


def test_module(device, dtype):
    sc, centres, valid = _data()
    m = SoftHistogram(centres.float(), sigma=0.3, n_neighbours=3).to(device)
    assert "centres" in dict(m.named_buffers()) and m.k == 12
    z = m(sc.to(device=device, dtype=dtype), valid.to(device))
    assert z.dtype == dtype and z.device.type == device.type
    ref = soft_histogram(sc, centres.float().double(), valid, sigma=0.3, n_neighbours=3)
    assert torch.allclose(z.double().cpu(), ref, atol=2e-6)


def test_exception():
    sc, centres, valid = _data()
    with pytest.raises(ValueError, match="'n_neighbours' parameter must be a int in \\[1, 12\\]"):
        soft_histogram(sc, centres, sigma=0.3, n_neighbours=13)
    with pytest.raises(ValueError, match="'sigma' parameter"):
        soft_histogram(sc, centres, sigma=0.0)
    with pytest.raises(ValueError, match="'centres' must have shape \\[K, 6\\] to match"):
        soft_histogram(sc, centres[:, :5], sigma=0.3)
    with pytest.raises(ValueError, match="'valid' must have shape"):
        soft_histogram(sc, centres, valid[:, :3], sigma=0.3)
    with pytest.raises(TypeError, match="'centres' must be a floating-point tensor"):
        SoftHistogram(centres.long(), sigma=0.3)
