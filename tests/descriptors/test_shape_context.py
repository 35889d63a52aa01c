"""Shape contexts: a per-point loop reference, invariances, bin geometry, padding, float32/float64 agreement."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.descriptors.contour import outline_points_batch
from torchsil.descriptors.shape_context import (ANGULAR_OFFSET, R_INNER, R_OUTER, ShapeContext, radial_edges, shape_context,
                                    silhouette_height)


def shape_context_loop(points, valid=None, n_radial=5, n_angular=12, r_inner=R_INNER, r_outer=R_OUTER):
    """Slow reference: one point at a time, one neighbour at a time, in Python floats (the documented rule)."""
    B, N, _ = points.shape
    P = points.detach().cpu().double().tolist()
    V = [[True] * N for _ in range(B)] if valid is None else valid.cpu().tolist()
    out = torch.zeros(B, N, n_radial * n_angular, dtype=torch.float64)
    e0 = radial_edges(n_radial, r_inner, r_outer)[0]
    c_r = (n_radial - 1) / math.log((r_outer / r_inner) ** 2) if n_radial > 1 else 1.0
    for b in range(B):
        vs = [P[b][i][1] for i in range(N) if V[b][i]]
        h = max(vs) - min(vs) if vs else 0.0
        if h <= 0:
            continue
        loge0 = math.log((h * e0) * (h * e0))
        for i in range(N):
            if not V[b][i]:
                continue
            hist = [0.0] * (n_radial * n_angular)
            for j in range(N):
                if j == i or not V[b][j]:
                    continue
                dx = P[b][i][0] - P[b][j][0]
                dy = P[b][j][1] - P[b][i][1]
                d2 = dx * dx + dy * dy
                r = 0 if d2 == 0 else min(max(math.floor((math.log(d2) - loge0) * c_r) + 1, 0), n_radial)
                if r == n_radial:
                    continue
                a = math.floor((math.atan2(dy, dx) + math.pi) * (n_angular / (2 * math.pi)) + ANGULAR_OFFSET)
                hist[r * n_angular + a % n_angular] += 1
            total = sum(hist)
            if total:
                out[b, i] = torch.tensor(hist, dtype=torch.float64) * (1.0 / total)  # as the fast code
    return out


def _random_points(B, N, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, N, 2, generator=g, dtype=torch.float64) * torch.tensor([40.0, 100.0], dtype=torch.float64)
            ).to(dtype)


def test_smoke():
    sc = shape_context(_random_points(2, 30, 0))
    assert sc.shape == (2, 30, 60)


def test_matches_loop_reference_float64():
    g = torch.Generator().manual_seed(1)
    pts = _random_points(4, 37, 1)
    pts[0, 5] = pts[0, 6]  # coincident points count in bin (0, A // 2)
    pts[1, :, 1] = 7.0  # height 0: no regions
    valid = torch.rand(4, 37, generator=g) > 0.2
    valid[2] = False  # a silhouette without valid points
    ref = shape_context_loop(pts, valid)
    for block in (None, 37 * 37, 100, 1):
        assert torch.equal(shape_context(pts, valid, block=block), ref)


@pytest.mark.parametrize("settings", [dict(n_radial=1, n_angular=1), dict(n_radial=3, n_angular=7, r_inner=0.05,
                                                                         r_outer=0.6)])
def test_matches_loop_reference_other_bins(settings):
    pts = _random_points(2, 25, 2)
    assert torch.equal(shape_context(pts, **settings), shape_context_loop(pts, None, **settings))


def test_loop_reference_float32_inputs():
    pts = _random_points(3, 40, 3, torch.float32)
    fast = shape_context(pts).double()
    ref = shape_context_loop(pts)
    same_rows = (fast - ref).abs().amax(-1) < 1e-6
    assert same_rows.float().mean() > 0.98  # a float32 rounding may move a pair lying within 1e-7 of an edge


def test_outlines_agree_across_float32_float64(stick_batch):
    # Regression: with angular edges at 45° (a half-bin offset) the diagonal runs of pixel outlines sat on an
    # edge and float32/float64 (and ONNX Runtime) binned them differently; the quarter-bin offset fixes it.
    p, v, _ = outline_points_batch(stick_batch[:8], 300)
    a = shape_context(p, v)
    b = shape_context(p.double(), v)
    assert (a.double() - b).abs().max() < 1e-6


def test_feature_bin_geometry():
    h = 100.0
    edges = [e * h for e in radial_edges(5, R_INNER, R_OUTER)]
    # centre point 0 at (50, 50) plus a top and bottom point that fix the height to 100 and lie far away
    base = [[50.0, 50.0], [0.0, 0.0], [0.0, 100.0]]
    cases = []
    for r in range(5):
        d = (edges[r] + (edges[r - 1] if r else 0.0)) / 2  # the middle of radial bin r
        for a, ang in [(0, 0.0), (3, 90.0), (6, 180.0), (9, 270.0), (1, 35.0)]:
            cases.append((r, a, d, ang))
    for r, a, d, ang in cases:
        t = math.radians(ang)
        pts = torch.tensor([base + [[50.0 + d * math.cos(t), 50.0 - d * math.sin(t)]]], dtype=torch.float64)
        sc = shape_context(pts)
        assert sc[0, 0].nonzero().flatten().tolist() == [r * 12 + a], (r, a, d, ang)
    # beyond r_outer: not counted, the histogram is empty
    pts = torch.tensor([base + [[50.0 + edges[-1] + 0.1, 50.0]]], dtype=torch.float64)
    assert (shape_context(pts)[0, 0] == 0).all()


def test_normalised_by_own_region():
    sc = shape_context(_random_points(2, 50, 4))
    s = sc.sum(-1)
    assert torch.all(((s - 1).abs() < 1e-12) | (s == 0))
    # a point alone in its region has an all-zero histogram; others are unaffected by it
    pts = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 100.0]]], dtype=torch.float64)
    sc = shape_context(pts)
    assert (sc[0, 3] == 0).all() and (sc[0, :3].sum(-1) == 1).all()


def test_translation_and_scale_invariance(stick_batch):
    p, v, _ = outline_points_batch(stick_batch[:4], 200)
    p = p.double()
    sc = shape_context(p, v)
    assert torch.equal(shape_context(p + torch.tensor([13.25, -7.5], dtype=torch.float64), v), sc)
    assert torch.equal(shape_context(p * 2.0, v), sc)
    assert torch.equal(shape_context(p * 0.5, v), sc)
    # a non-dyadic scale rounds coordinates; bins stay the same except for pairs within rounding of an edge
    diff = (shape_context(p * 1.37, v) - sc).abs().amax(-1)
    assert (diff > 1e-9).float().mean() < 0.01


def test_small_rotation_changes_it(stick_batch):
    p, v, _ = outline_points_batch(stick_batch[:4], 200)
    p = p.double()
    sc = shape_context(p, v)
    c = p.mean(1, keepdim=True)
    for deg, least in [(5.0, 0.02), (90.0, 0.2)]:
        t = math.radians(deg)
        rot = torch.tensor([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]], dtype=torch.float64)
        pr = (p - c) @ rot.T + c
        change = (shape_context(pr, v) - sc).abs().sum(-1).mean()  # L1 per histogram, of at most 2
        assert change > least, (deg, change)


def test_padding_neither_votes_nor_gets_histograms():
    pts = _random_points(2, 40, 5)
    sc = shape_context(pts)
    padded = torch.cat([pts, _random_points(2, 9, 6) + 20.0], dim=1)  # padding inside the point cloud
    valid = torch.cat([torch.ones(2, 40, dtype=torch.bool), torch.zeros(2, 9, dtype=torch.bool)], dim=1)
    out = shape_context(padded, valid)
    assert torch.equal(out[:, :40], sc) and (out[:, 40:] == 0).all()


def test_height():
    pts = torch.tensor([[[0.0, 3.0], [5.0, 10.0], [1.0, -50.0]]])
    assert silhouette_height(pts, torch.tensor([[True, True, False]])).item() == 7.0
    assert silhouette_height(pts, torch.zeros(1, 3, dtype=torch.bool)).item() == 0.0


def test_module_matches_function():
    pts = _random_points(2, 30, 7)
    m = ShapeContext(n_radial=4, n_angular=8, r_inner=0.03, r_outer=0.4, block=50)
    assert m.n_bins == 32
    assert torch.equal(m(pts), shape_context(pts, n_radial=4, n_angular=8, r_inner=0.03, r_outer=0.4))


def test_device_dtype(device, dtype):
    pts = _random_points(2, 30, 8).to(device=device, dtype=dtype)
    sc = shape_context(pts, torch.ones(2, 30, dtype=torch.bool, device=device))
    assert sc.dtype == dtype and sc.device.type == device.type
    assert (sc.double().cpu() - shape_context(pts.double().cpu())).abs().max() < 1e-5


def test_exception():
    pts = _random_points(2, 10, 9)
    with pytest.raises(ValueError, match="'points' must have shape \\[B, N, 2\\]"):
        shape_context(pts[..., :1])
    with pytest.raises(TypeError, match="'points' must be a floating-point tensor"):
        shape_context(pts.long())
    with pytest.raises(ValueError, match="'valid' must have shape \\[2, 10\\] to match 'points'"):
        shape_context(pts, torch.ones(2, 9, dtype=torch.bool))
    with pytest.raises(TypeError, match="'valid' must be a bool tensor"):
        shape_context(pts, torch.ones(2, 10))
    with pytest.raises(ValueError, match="'r_inner' parameter"):
        shape_context(pts, r_inner=0.5, r_outer=0.25)
    with pytest.raises(ValueError, match="'n_angular' parameter"):
        ShapeContext(n_angular=0)
    with pytest.raises(ValueError, match="'block' parameter"):
        shape_context(pts, block=0)
