"""SilhouetteDescriptor and fit_descriptor: composition, z independent of N, empty masks, config round trip."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchsil.descriptors.contour import outline_points_batch
from torchsil.descriptors.descriptor import SilhouetteDescriptor, fit_descriptor
from torchsil.descriptors.shape_context import shape_context
from torchsil.descriptors.soft_histogram import DEFAULT_SIGMA_SCALE, soft_histogram


def _rel(a, b):
    return (a - b).norm(dim=1) / b.norm(dim=1)


@pytest.fixture(scope="module")
def fitted(stick_batch):
    p, v, _ = outline_points_batch(stick_batch, 200)
    desc, info = fit_descriptor(p, v, k=32, seed=0, progress=False)
    return desc, info, p, v


def test_smoke(fitted):
    desc, info, p, v = fitted
    z = desc(p, v)
    assert z.shape == (24, 32) and desc.k == 32 and desc.n_points == 200
    assert torch.allclose(z.sum(1), torch.ones(24))
    for key in ("inertia", "n_iter", "sigma", "median_nn_distance", "n_shape_contexts", "seconds_kmeans"):
        assert key in info
    assert info["n_shape_contexts"] == 24 * 200
    assert info["sigma"] == pytest.approx(DEFAULT_SIGMA_SCALE * info["median_nn_distance"])


def test_is_shape_context_then_soft_histogram(fitted):
    desc, _, p, v = fitted
    sc = shape_context(p, v)
    z = soft_histogram(sc, desc.soft_histogram.centres, v, sigma=desc.soft_histogram.sigma,
                       n_neighbours=desc.soft_histogram.n_neighbours)
    assert torch.equal(desc(p, v), z)


def test_z_independent_of_n(fitted, stick_batch):
    desc = fitted[0]
    z300, _ = desc.from_masks(stick_batch, 300)
    z600, _ = desc.from_masks(stick_batch, 600)
    same = _rel(z300, z600)
    between = _rel(z600, z600.roll(1, 0))  # different figures
    assert same.max() < 0.1 and same.max() < 0.5 * between.min(), (same.max(), between.min())


def test_from_masks_empty(fitted, stick_batch):
    desc = fitted[0]
    ms = np.concatenate([stick_batch[:2], np.zeros((1, 128, 128), np.uint8)])
    z, empty = desc.from_masks(ms)
    assert empty.tolist() == [False, False, True] and (z[2] == 0).all()
    p, v, _ = outline_points_batch(ms, desc.n_points)
    assert torch.equal(z, desc(p, v))


def test_config_round_trip(fitted):
    desc, _, p, v = fitted
    state = desc.state_dict()
    assert list(state) == ["soft_histogram.centres"]
    again = SilhouetteDescriptor(state["soft_histogram.centres"], **desc.config)
    assert torch.equal(again(p, v), desc(p, v))
    assert all(isinstance(val, (bool, int, float)) or val is None for val in desc.config.values())


def test_fit_reproducible(stick_batch):
    p, v, _ = outline_points_batch(stick_batch[:12], 100)
    a, ia = fit_descriptor(p, v, k=8, seed=3, max_samples=600, progress=False)
    b, ib = fit_descriptor(p, v, k=8, seed=3, max_samples=600, progress=False)
    assert torch.equal(a.soft_histogram.centres, b.soft_histogram.centres) and ia["n_samples"] == 600
    c, _ = fit_descriptor(p, v, k=8, seed=4, max_samples=600, sigma=0.2, progress=False)
    assert c.soft_histogram.sigma == 0.2 and not torch.equal(a.soft_histogram.centres, c.soft_histogram.centres)


def test_device_dtype(fitted, device, dtype):
    desc, _, p, v = fitted
    z = desc.to(device)(p.to(device=device, dtype=dtype), v.to(device))
    assert z.dtype == dtype and z.device.type == device.type
    # float32 and float64 bins agree except a pair within rounding of an edge (shape_context docstring)
    assert _rel(z.double().cpu(), desc.cpu()(p.double(), v)).max() < 2e-3


def test_exception(fitted):
    desc, _, p, v = fitted
    with pytest.raises(ValueError, match="'centres' must have shape \\[K, 60\\]"):
        SilhouetteDescriptor(torch.rand(8, 59), sigma=0.1)
    with pytest.raises(ValueError, match="'valid' must have shape"):
        desc(p, v[:, :10])
    with pytest.raises(ValueError, match="'valid' must mark at least k = 32 points"):
        fit_descriptor(p[:1, :20], v[:1, :20], k=32, progress=False)
    with pytest.raises(ValueError, match="'n_neighbours' parameter"):
        fit_descriptor(p, v, k=4, n_neighbours=5, progress=False)
