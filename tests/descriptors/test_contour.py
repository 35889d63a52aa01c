"""Outline points: even arc-length sampling over outer contour and holes, speck and empty rules."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchsil.descriptors.contour import EmptySilhouetteError, outline_points, outline_points_batch


def _rect(h=128, w=128, box=(30, 20, 70, 100)):
    m = np.zeros((h, w), np.uint8)
    x0, y0, x1, y1 = box
    m[y0:y1 + 1, x0:x1 + 1] = 1
    return m


def test_smoke(masks):
    pts = outline_points(masks.ellipse(), 400)
    assert pts.shape == (400, 2) and pts.dtype == torch.float32
    assert torch.isfinite(pts).all()


def test_rectangle_points_on_boundary_evenly_spaced():
    x0, y0, x1, y1 = 30, 20, 70, 100
    n = 240
    pts = outline_points(_rect(box=(x0, y0, x1, y1)), n).double()
    u, v = pts[:, 0], pts[:, 1]
    on_edge = ((u - x0).abs() < 1e-4) | ((u - x1).abs() < 1e-4) | ((v - y0).abs() < 1e-4) | ((v - y1).abs() < 1e-4)
    assert on_edge.all()  # the contour runs through the boundary pixels' centres
    perimeter = 2 * ((x1 - x0) + (y1 - y0))
    step = (pts.roll(-1, 0) - pts).norm(dim=1)  # [N] chords; equal to the arc step except across corners
    assert torch.allclose(step.median(), torch.tensor(perimeter / n, dtype=torch.float64), atol=1e-4)
    assert (step <= perimeter / n + 1e-4).all() and (step >= perimeter / n / math.sqrt(2) - 1e-4).all()


def test_holes_get_points_in_proportion_to_length(masks):
    outer, inner = 50, 20
    pts = outline_points(masks.ring(outer=outer, inner=inner), 700)
    r = (pts - 64.0).norm(dim=1)
    on_inner = (r < (outer + inner) / 2).float().mean().item()
    assert abs(on_inner - inner / (outer + inner)) < 0.03  # arc length shared by contour length
    assert ((r - inner).abs() < 2).sum() + ((r - outer).abs() < 2).sum() == 700


def test_specks_ignored(masks):
    base = masks.ellipse()
    noisy = base.copy()
    noisy[5, 5] = 1  # an isolated foreground pixel
    noisy[64, 64] = 0  # a one-pixel hole inside the ellipse
    noisy[120:122, 120:122] = 1  # a 2 x 2 blob
    assert torch.equal(outline_points(noisy, 300), outline_points(base, 300))
    # a real second blob is kept
    big = base.copy()
    big[5:25, 5:25] = 1
    pts = outline_points(big, 300)
    assert ((pts[:, 0] < 30) & (pts[:, 1] < 30)).sum() > 20


@pytest.mark.parametrize("pixels", [0, 5])
def test_empty_raises(pixels):
    m = np.zeros((64, 64), np.uint8)
    m.reshape(-1)[:pixels] = 1
    with pytest.raises(EmptySilhouetteError, match="no usable outline"):
        outline_points(m, 100)


def test_batch_empty_flag(masks):
    ms = np.stack([masks.ellipse(), np.zeros((128, 128), np.uint8), masks.stick_figure(seed=1)])
    points, valid, empty = outline_points_batch(ms, 200)
    assert points.shape == (3, 200, 2) and valid.shape == (3, 200) and empty.tolist() == [False, True, False]
    assert valid[0].all() and not valid[1].any() and valid[2].all()
    assert (points[1] == 0).all()
    assert torch.equal(points[2], outline_points(ms[2], 200))


def test_numpy_and_torch_agree(masks):
    m = masks.stick_figure(seed=3)
    a = outline_points(m, 150)
    b = outline_points(torch.from_numpy(m).bool(), 150)
    c = outline_points(m.astype(np.float64) * 255, 150)
    assert torch.equal(a, b) and torch.equal(a, c)


def test_device_follows_tensor(masks, device):
    m = torch.from_numpy(masks.ellipse()).to(device)
    pts = outline_points(m, 50)
    assert pts.device.type == device.type
    p, v, e = outline_points_batch(m[None], 50)
    assert p.device.type == v.device.type == e.device.type == device.type


@pytest.mark.parametrize("n", [1, 7, 400, 1000])
def test_cardinality(masks, n):
    assert outline_points(masks.ellipse(), n).shape == (n, 2)


def test_exception(masks):
    with pytest.raises(ValueError, match="'mask' must have shape \\[H, W\\]"):
        outline_points(np.zeros((2, 8, 8)), 10)
    with pytest.raises(ValueError, match="'masks' must have shape \\[B, H, W\\]"):
        outline_points_batch(np.zeros((8, 8)), 10)
    with pytest.raises(TypeError, match="'mask' must be a numpy array or a torch.Tensor"):
        outline_points([[0, 1]], 10)
    with pytest.raises(ValueError, match="'n_points' parameter"):
        outline_points(masks.ellipse(), 0)
    with pytest.raises(ValueError, match="'min_contour_fraction' parameter"):
        outline_points(masks.ellipse(), 10, min_contour_fraction=2.0)
