"""Shape contexts: a per-point loop reference, invariances, bin geometry, padding, float32/float64 agreement."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchsil.descriptors.contour import outline_points_batch
from torchsil.descriptors import shape_context as sc_module
from torchsil.descriptors.shape_context import (ANGULAR_OFFSET, R_INNER, R_OUTER, ShapeContext, angular_thresholds,
                                                kernel_backend, radial_edges, shape_context, silhouette_height)

BACKENDS = ["torch", "c"] if kernel_backend() == "c" else ["torch"]


def _angle_bin(X, Y, n_angular):
    """The documented angular rule for one vector (X, Y) (image-up as up), in Python floats."""
    edges = sorted(((4 * a - 1) % (4 * n_angular), a) for a in range(n_angular))  # (a − ¼)/A turns, in quarters·A
    tangents = [[], [], [], []]
    for m, _ in edges:
        q = m // n_angular
        tangents[q].append(math.tan((m - q * n_angular) / n_angular * (math.pi / 2)))
    lower = Y < 0 or (Y == 0 and X < 0)
    Xp, Yp = (-X, -Y) if lower else (X, Y)
    odd = Xp <= 0
    p, q = (Yp, -Xp) if odd else (Xp, Yp)
    quad = 2 * lower + odd
    c = sum(len(t) for t in tangents[:quad]) + sum(q >= p * t for t in tangents[quad])
    return (edges[0][1] - 1 + c) % n_angular


def shape_context_loop(points, valid=None, n_radial=5, n_angular=12, r_inner=R_INNER, r_outer=R_OUTER):
    """Slow reference: one point at a time, one neighbour at a time, in Python floats (the documented rule)."""
    B, N, _ = points.shape
    P = points.detach().cpu().double().tolist()
    V = [[True] * N for _ in range(B)] if valid is None else valid.cpu().tolist()
    out = torch.zeros(B, N, n_radial * n_angular, dtype=torch.float64)
    for b in range(B):
        vs = [P[b][i][1] for i in range(N) if V[b][i]]
        h = max(vs) - min(vs) if vs else 0.0
        if h <= 0:
            continue
        T = [(h * e) * (h * e) for e in radial_edges(n_radial, r_inner, r_outer)]  # squared edges
        for i in range(N):
            if not V[b][i]:
                continue
            hist = [0.0] * (n_radial * n_angular)
            for j in range(N):
                if j == i or not V[b][j]:
                    continue
                X = P[b][j][0] - P[b][i][0]
                Y = P[b][i][1] - P[b][j][1]
                d2 = X * X + Y * Y
                r = sum(d2 >= t for t in T)
                if r == n_radial:
                    continue
                hist[r * n_angular + _angle_bin(X, Y, n_angular)] += 1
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
        assert torch.equal(shape_context(pts, valid, block=block, backend="torch"), ref)
    if "c" in BACKENDS:
        assert torch.equal(shape_context(pts, valid, backend="c"), ref)


@pytest.mark.parametrize("settings", [dict(n_radial=1, n_angular=1), dict(n_radial=3, n_angular=7, r_inner=0.05,
                                                                         r_outer=0.6)])
@pytest.mark.parametrize("backend", BACKENDS)
def test_matches_loop_reference_other_bins(settings, backend):
    pts = _random_points(2, 25, 2)
    assert torch.equal(shape_context(pts, backend=backend, **settings), shape_context_loop(pts, None, **settings))


@pytest.mark.parametrize("n_angular", [12, 7, 8, 1, 5])
@pytest.mark.parametrize("backend", BACKENDS)
def test_points_on_edges(n_angular, backend):
    # A pair exactly on an angular edge in float64 (q = p·t with the rule's rounded tangent t, so the rule's
    # sign test ties) goes to the bin above the edge; so do the pixel-grid directions and the axes, whose
    # bins are known from the angle alone (the edges are 3.75° or more away from them for A = 12).
    tangents, base, first = angular_thresholds(n_angular)
    vecs, expect = [], []
    for quad in range(4):
        for k, t in enumerate(tangents[quad]):
            p = 2.0 ** math.floor(math.log2(5.0 / math.hypot(1.0, t)))  # a power of 2: q = fl(p·t) = p·t
            q = p * t
            X, Y = [(p, q), (-q, p), (-p, -q), (q, -p)][quad]  # rotate (p, q) by quad·π/2: exact
            vecs.append((X, Y))
            expect.append((first - 1 + base[quad] + k + 1) % n_angular)
    w = 360.0 / n_angular
    for deg in [0, 45, 90, 135, 180, 225, 270, 315, 26.565051177, 63.434948823, 18.434948949, 71.565051177]:
        for sign in (1, -1):
            ang = (sign * deg) % 360
            t = math.radians(ang)
            vecs.append((6.0 * math.cos(t), 6.0 * math.sin(t)))
            expect.append(int(math.floor((ang / w + ANGULAR_OFFSET))) % n_angular)
    # point 0 at the origin (so that u_1 − u_0 = X and v_0 − v_1 = Y exactly), the other end of each vector as
    # point 1, two far points fixing the height to 100
    pts = torch.tensor([[[0.0, 0.0], [X, -Y], [-60.0, -50.0], [-60.0, 50.0]] for X, Y in vecs],
                       dtype=torch.float64)
    out = shape_context(pts, n_angular=n_angular, backend=backend)
    ref = shape_context_loop(pts, n_angular=n_angular)
    assert torch.equal(out, ref)
    got = out[:, 0].argmax(-1) % n_angular
    on_edge = len(expect) - 24
    assert got[:on_edge].tolist() == expect[:on_edge]
    if n_angular == 12:  # the grid directions: far from every edge, so the bin is the interval rule's
        assert got[on_edge:].tolist() == expect[on_edge:]
    # the opposite pair (point 1 seen from point 0's other side) is in the opposite bin when A is even
    if n_angular % 2 == 0:
        back = out[:, 1].argmax(-1) % n_angular
        assert ((back - got) % n_angular == n_angular // 2).all()


def _old_rule(points, n_radial=5, n_angular=12):
    """The rule before the sign tests: floor of log d² and of atan2 (float64, vectorised, no padding)."""
    p = points.double()
    B, N, _ = p.shape
    h = p[..., 1].amax(1) - p[..., 1].amin(1)
    e0 = radial_edges(n_radial, R_INNER, R_OUTER)[0]
    c_r = (n_radial - 1) / math.log((R_OUTER / R_INNER) ** 2)
    dx = p[:, :, None, 0] - p[:, None, :, 0]
    dy = p[:, None, :, 1] - p[:, :, None, 1]
    d2 = dx * dx + dy * dy
    r = ((d2.log() - torch.log((h * e0) ** 2)[:, None, None]) * c_r).floor().add(1).clamp(0, n_radial)
    a = ((torch.atan2(dy, dx) + math.pi) * (n_angular / (2 * math.pi)) + ANGULAR_OFFSET).floor() % n_angular
    ok = (r < n_radial) & ~torch.eye(N, dtype=torch.bool)
    idx = torch.where(ok, r * n_angular + a, n_radial * n_angular).long()
    hist = torch.zeros(B, N, n_radial * n_angular + 1, dtype=torch.float64).scatter_add_(
        2, idx, torch.ones_like(idx, dtype=torch.float64))[..., :-1]
    return hist / hist.sum(-1, keepdim=True).clamp_min(1.0)


def test_same_bins_as_the_atan2_log_rule(stick_batch):
    # the sign-test rule is the atan2/floor-log rule with the rounding at the edges pinned down: on outlines
    # and random points they differ only for pairs within a rounding of an edge (a rare row, by one pair)
    p, v, _ = outline_points_batch(stick_batch[:8], 300)
    assert bool(v.all())
    for pts in (p.double(), _random_points(4, 200, 11)):
        diff = (shape_context(pts) - _old_rule(pts)).abs().amax(-1)
        assert (diff > 1e-9).float().mean() < 0.002


@pytest.mark.skipif("c" not in BACKENDS, reason="no C compiler here: the torch ops are the only backend")
def test_kernel_equals_torch_ops_float32(stick_batch):
    p, v, _ = outline_points_batch(stick_batch[:12], 400)
    v[0, 350:] = False
    assert torch.equal(shape_context(p, v, backend="c"), shape_context(p, v, backend="torch"))
    assert torch.equal(shape_context(p * 3.0, v, backend="c"), shape_context(p * 3.0, v, backend="torch"))


@pytest.mark.skipif("c" not in BACKENDS, reason="no C compiler here: the torch ops are the only backend")
@pytest.mark.parametrize("threads", [2, 3])
def test_kernel_split_over_threads_counts_the_same(stick_batch, threads):
    """A batch split over several threads (uneven pieces, a piece under the per-thread minimum) gives exactly the
    one-thread counts, and the torch ops' histograms."""
    p, v, _ = outline_points_batch(np.concatenate([stick_batch, stick_batch[:3]]), 400)  # 27: 13 + 14, 9 + 9 + 9
    v[3, 200:] = False
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = shape_context(p, v, backend="c")
        torch.set_num_threads(threads)
        many = shape_context(p, v, backend="c")
    finally:
        torch.set_num_threads(before)
    assert torch.equal(many, one) and torch.equal(many, shape_context(p, v, backend="torch"))


def test_kernel_builds_fresh_and_falls_back(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHSIL_CACHE", str(tmp_path))
    fresh = sc_module._CKernel()
    pts = _random_points(2, 30, 12)
    if fresh.available():  # a compiler is here: a fresh build in an empty cache works
        assert list(tmp_path.glob("shape_context_*.so"))
        assert torch.equal(fresh.counts(pts, torch.ones(2, 30, dtype=torch.bool),
                                        sc_module._radial_thresholds(silhouette_height(pts, torch.ones(2, 30, dtype=torch.bool)),
                                                                     5, R_INNER, R_OUTER), 5, 12).double(),
                           sc_module._shape_context_torch(pts, torch.ones(2, 30, dtype=torch.bool),
                                                          None, sc_module._radial_thresholds(
                                                              silhouette_height(pts, torch.ones(2, 30, dtype=torch.bool)),
                                                              5, R_INNER, R_OUTER),
                                                          torch.ones(2, 30, dtype=torch.bool), 5, 12, 1000))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    broken = sc_module._CKernel()
    assert not broken.available() and "no-such-compiler" in broken.why_not(pts)
    monkeypatch.delenv("CC")
    monkeypatch.setenv("TORCHSIL_SC_KERNEL", "torch")
    off = sc_module._CKernel()
    assert not off.available() and "TORCHSIL_SC_KERNEL" in off.why_not(pts)
    monkeypatch.setattr(sc_module, "_kernel", off)  # no kernel: "auto" uses torch ops, "c" says why not
    assert torch.equal(shape_context(pts), shape_context_loop(pts))
    with pytest.raises(RuntimeError, match="C shape-context kernel is not available"):
        shape_context(pts, backend="c")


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
    with pytest.raises(ValueError, match="'backend' parameter"):
        shape_context(pts, backend="cuda")
    with pytest.raises(RuntimeError, match="float32/float64 CPU tensors"):
        shape_context(pts.to(torch.bfloat16), backend="c")
