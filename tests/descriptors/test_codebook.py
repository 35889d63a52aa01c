"""k-means codebook: known clusters, seeded reproducibility, empty clusters, the Lloyd fixed point."""
from __future__ import annotations

import pytest
import torch

from torchsil.descriptors.codebook import assign, fit_codebook


def _blobs(seed=0, n=200, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    means = torch.tensor([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 5.0]], dtype=dtype)
    x = torch.cat([m + 0.3 * torch.randn(n, 3, generator=g, dtype=dtype) for m in means])
    return x, means


def _match(centres, means):
    """Max distance from each true mean to its nearest centre."""
    return torch.cdist(means, centres).min(dim=1).values.max().item()


def test_known_clusters():
    x, means = _blobs()
    centres, info = fit_codebook(x, 4, seed=0)
    assert centres.shape == (4, 3)
    assert _match(centres, means) < 0.06  # 0.3 / sqrt(200) per coordinate
    assert info["converged"] and info["n_empty"] == 0 and info["counts"].tolist() == [200] * 4


def test_lloyd_fixed_point_against_loop():
    g = torch.Generator().manual_seed(3)
    x = torch.rand(300, 5, generator=g, dtype=torch.float64)
    centres, info = fit_codebook(x, 6, seed=1, tol=0.0, max_iter=300)
    assert info["converged"]
    # slow reference: assign every row by a loop over centres, recompute each mean
    for j in range(6):
        members = [x[i] for i in range(300)
                   if min(range(6), key=lambda c: float(((x[i] - centres[c]) ** 2).sum())) == j]
        assert torch.allclose(torch.stack(members).mean(0), centres[j], atol=1e-12)
    inertia = sum(float(((x[i] - centres) ** 2).sum(1).min()) for i in range(300))
    assert abs(inertia - info["inertia"]) < 1e-9


def test_seeded_reproducibility():
    g = torch.Generator().manual_seed(4)
    x = torch.rand(500, 4, generator=g)
    a, ia = fit_codebook(x, 10, seed=7)
    b, ib = fit_codebook(x, 10, seed=7)
    c, _ = fit_codebook(x, 10, seed=8)
    assert torch.equal(a, b) and ia["inertia"] == ib["inertia"]
    assert not torch.equal(a, c)


def test_kmeans_pp_never_repeats_a_point():
    x = torch.randn(12, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    centres, info = fit_codebook(x, 12, seed=0)
    assert info["inertia"] < 1e-12 and info["n_empty"] == 0  # each point is its own centre


def test_empty_cluster_reseeded():
    x, means = _blobs(n=50)
    init = torch.cat([means[:3], torch.tensor([[100.0, 100.0, 100.0]], dtype=x.dtype)])  # one centre far away
    centres, info = fit_codebook(x, 4, init=init)
    assert info["n_reseeded"] >= 1 and info["n_empty"] == 0
    assert _match(centres, means) < 0.15  # the re-seeded centre found the fourth blob


def test_n_init_keeps_best():
    x = torch.rand(400, 2, generator=torch.Generator().manual_seed(6))
    _, info = fit_codebook(x, 8, n_init=3, seed=0)
    assert len(info["runs"]) == 3 and info["inertia"] == min(info["runs"])


def test_max_samples():
    x, means = _blobs(n=500)
    centres, info = fit_codebook(x, 4, max_samples=300)
    assert info["n_samples"] == 300 and _match(centres, means) < 0.3  # about 75 samples per blob


def test_assign():
    x = torch.tensor([[0.0, 0.0], [2.0, 2.0], [0.4, 0.0]])
    c = torch.tensor([[0.0, 0.0], [2.0, 2.0]])
    labels, d2 = assign(x, c)
    assert labels.tolist() == [0, 1, 0] and torch.allclose(d2, torch.tensor([0.0, 0.0, 0.16]))


def test_device_dtype(device, dtype):
    x, means = _blobs(dtype=dtype)
    centres, _ = fit_codebook(x.to(device), 4, seed=0)
    assert centres.dtype == dtype and centres.device.type == device.type
    assert _match(centres.cpu(), means) < 0.06


def test_exception():
    x = torch.rand(5, 2)
    with pytest.raises(ValueError, match="'k' parameter must be a int in \\[1, 5\\]"):
        fit_codebook(x, 6)
    with pytest.raises(ValueError, match="'shape_contexts' must have shape \\[M, D\\]"):
        fit_codebook(x[None], 2)
    with pytest.raises(ValueError, match="must be finite"):
        fit_codebook(torch.tensor([[float("nan"), 0.0], [1.0, 1.0]]), 1)
    with pytest.raises(ValueError, match="'init' must have shape"):
        fit_codebook(x, 2, init=torch.zeros(3, 2))
    with pytest.raises(ValueError, match="'n_init' parameter must be 1"):
        fit_codebook(x, 2, init=torch.zeros(2, 2), n_init=2)
