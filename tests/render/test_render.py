"""Rasteriser: fast row spans against slow per-pixel references, precision, conventions, symmetry, checks."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchsil.render.body import BodyModel, body_model, body_points
from torchsil.render.camera import Camera, horizontal_axes
from torchsil.render.silhouettes import capsule_row_spans, fill_row_spans, project_capsules, render_silhouettes
from torchsil.mocap.skeleton import Skeleton

F64 = torch.float64


# --- slow references ------------------------------------------------------------------------------------
def ref_capsule_margin(a, b, ra, rb, H, W):
    """min over t in [0, 1] of |p - c(t)| - r(t) at every pixel centre p, by ternary search (g is convex).

    The 2D tapered capsule is the union of the discs (c(t), r(t)); a pixel is inside iff the margin <= 0.
    """
    v, u = np.mgrid[0:H, 0:W].astype(np.float64) + 0.5
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)

    def g(t):
        cx, cy = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
        return np.hypot(u - cx, v - cy) - (ra + t * (rb - ra))

    lo, hi = np.zeros_like(u), np.ones_like(u)
    for _ in range(120):
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        left = g(m1) > g(m2)
        lo, hi = np.where(left, m1, lo), np.where(left, hi, m2)
    return np.minimum(np.minimum(g(lo), g(np.zeros_like(u))), g(np.ones_like(u)))


def ref_render(a, b, ra, rb, visible, hull, H, W):
    """Per pose: each visible capsule by ref_capsule_margin; hull groups filled per row between their
    leftmost and rightmost member pixel. Returns (masks [B, H, W] bool, |margin| [B, H, W])."""
    B, S = ra.shape
    masks = np.zeros((B, H, W), bool)
    margin = np.full((B, H, W), np.inf)
    for i in range(B):
        groups: dict[int, np.ndarray] = {}
        for s in range(S):
            if not visible[i, s]:
                continue
            mg = ref_capsule_margin(a[i, s], b[i, s], float(ra[i, s]), float(rb[i, s]), H, W)
            margin[i] = np.minimum(margin[i], np.abs(mg))
            inside = mg <= 0
            h = -1 if hull is None else int(hull[s])
            if h < 0:
                masks[i] |= inside
            else:
                groups[h] = groups.get(h, np.zeros((H, W), bool)) | inside
        for cover in groups.values():
            for row in range(H):
                cols = np.nonzero(cover[row])[0]
                if cols.size:
                    masks[i, row, cols.min(): cols.max() + 1] = True
    return masks, margin


def ref_convex_hull(discs, H, W, n_dirs=7200):
    """Pixel centres inside the convex hull of discs [(cx, cy, r)]: p in hull iff n.p <= max_k (n.c_k + r_k)
    for every direction n (support functions), checked on n_dirs directions."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64) + 0.5
    th = np.linspace(0, 2 * np.pi, n_dirs, endpoint=False)
    inside = np.ones((H, W), bool)
    for c, s in zip(np.cos(th), np.sin(th)):
        support = max(c * cx + s * cy + r for cx, cy, r in discs)
        inside &= c * u + s * v <= support
    return inside


# --- helpers ----------------------------------------------------------------------------------------------
def random_capsules(B, S, H, W, seed, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    a = torch.rand(B, S, 2, generator=g, dtype=F64) * torch.tensor([W + 8.0, H + 8.0], dtype=F64) - 4
    d = torch.randn(B, S, 2, generator=g, dtype=F64) * 6
    b = a + d
    ra = torch.rand(B, S, generator=g, dtype=F64) * 5
    rb = torch.rand(B, S, generator=g, dtype=F64) * 5
    # special cases: a ball, one disc holding the other, equal radii, zero radius end, invisible
    b[:, 0] = a[:, 0]
    b[:, 1] = a[:, 1] + torch.tensor([1.5, 0.5], dtype=F64)
    ra[:, 1], rb[:, 1] = 5.0, 1.0
    rb[:, 2] = ra[:, 2]
    rb[:, 3] = 0.0
    vis = torch.ones(B, S, dtype=torch.bool)
    vis[:, 4] = False
    return a.to(dtype), b.to(dtype), ra.to(dtype), rb.to(dtype), vis


def fast_render(a, b, ra, rb, vis, hull, H, W):
    rows = torch.arange(H, dtype=a.dtype) + 0.5
    lo, hi = capsule_row_spans(a, b, ra, rb, vis, rows)
    if hull is not None:
        K = int(hull.max()) + 1
        item = torch.where(hull >= 0, hull, torch.arange(hull.numel()) + K)
        uniq, item = torch.unique(item, return_inverse=True)
        idx = item[None, :, None].expand_as(lo)
        lo = lo.new_full((lo.shape[0], uniq.numel(), H), math.inf).scatter_reduce(1, idx, lo, "amin")
        hi = hi.new_full((hi.shape[0], uniq.numel(), H), -math.inf).scatter_reduce(1, idx, hi, "amax")
    return fill_row_spans(lo, hi, W)


def planar_t_pose() -> Skeleton:
    """A left-right symmetric T-pose skeleton with every point in the plane z = 0 (y up)."""
    names = ("hips", "lhip", "lknee", "lankle", "rhip", "rknee", "rankle", "chest", "neck",
             "lshoulder", "lelbow", "rshoulder", "relbow")
    parents = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 7, 9, 7, 11)
    off = torch.tensor([[0, 0.9, 0], [0.09, -0.05, 0], [0, -0.42, 0], [0, -0.4, 0], [-0.09, -0.05, 0],
                        [0, -0.42, 0], [0, -0.4, 0], [0, 0.3, 0], [0, 0.18, 0], [0.17, 0.0, 0],
                        [0.28, 0, 0], [-0.17, 0.0, 0], [-0.28, 0, 0]], dtype=F64)
    ends = {3: torch.tensor([0, -0.05, 0], dtype=F64), 6: torch.tensor([0, -0.05, 0], dtype=F64),
            8: torch.tensor([0, 0.22, 0], dtype=F64), 10: torch.tensor([0.27, 0, 0], dtype=F64),
            12: torch.tensor([-0.27, 0, 0], dtype=F64)}
    return Skeleton(names, parents, off, ("ZXY",) * 13, ends, "y")


@pytest.fixture(scope="module")
def walk():
    from torchsil.mocap.deepmimic import load_deepmimic

    motion = load_deepmimic("humanoid3d_walk")
    sk = motion.skeleton
    return sk, body_model(sk), body_points(motion)


def rotate_about_up(points, alpha_deg, up, centre):
    ia, ib, _ = horizontal_axes(up)
    al = math.radians(alpha_deg)
    rel = points - centre
    out = rel.clone()
    out[..., ia] = math.cos(al) * rel[..., ia] - math.sin(al) * rel[..., ib]
    out[..., ib] = math.sin(al) * rel[..., ia] + math.cos(al) * rel[..., ib]
    return out + centre


# --- tests ------------------------------------------------------------------------------------------------
class TestRowSpans:
    def test_smoke(self, device, dtype):
        a, b, ra, rb, vis = (t.to(device) for t in random_capsules(2, 6, 16, 20, seed=0, dtype=dtype))
        lo, hi = capsule_row_spans(a, b, ra, rb, vis, torch.arange(16, device=device, dtype=dtype) + 0.5)
        assert lo.shape == hi.shape == (2, 6, 16) and lo.dtype == dtype and lo.device.type == device.type
        masks = fill_row_spans(lo, hi, 20)
        assert masks.shape == (2, 16, 20) and masks.dtype == torch.bool

    @pytest.mark.parametrize("seed", [0, 1, 2])
    def test_capsules_match_per_pixel_reference(self, seed):
        H, W = 24, 28
        a, b, ra, rb, vis = random_capsules(3, 8, H, W, seed)
        fast = fast_render(a, b, ra, rb, vis, None, H, W).numpy()
        ref, margin = ref_render(a.numpy(), b.numpy(), ra.numpy(), rb.numpy(), vis.numpy(), None, H, W)
        differ = fast != ref
        assert not (differ & (margin > 1e-7)).any(), f"{int(differ.sum())} pixels differ away from an edge"
        assert differ.sum() <= 1
        assert ref.any(1).any(1).all()  # every pose draws something

    def test_hull_groups_match_reference(self):
        H, W = 30, 30
        a, b, ra, rb, vis = random_capsules(2, 8, H, W, seed=5)
        hull = torch.tensor([-1, 0, 0, -1, 1, 1, 0, -1])
        fast = fast_render(a, b, ra, rb, vis, hull, H, W).numpy()
        ref, margin = ref_render(a.numpy(), b.numpy(), ra.numpy(), rb.numpy(), vis.numpy(), hull.numpy(), H, W)
        assert (fast != ref).sum() <= 1

    def test_all_pairs_give_the_convex_hull(self):
        # four discs with all six pair-capsules in one group = the convex hull of the four discs
        H, W = 40, 40
        discs = [(8.3, 9.1, 3.0), (30.2, 11.7, 4.5), (27.9, 33.4, 2.0), (10.6, 28.8, 5.5)]
        pairs = [(i, j) for i in range(4) for j in range(i + 1, 4)]
        a = torch.tensor([[discs[i][:2] for i, _ in pairs]], dtype=F64)
        b = torch.tensor([[discs[j][:2] for _, j in pairs]], dtype=F64)
        ra = torch.tensor([[discs[i][2] for i, _ in pairs]], dtype=F64)
        rb = torch.tensor([[discs[j][2] for _, j in pairs]], dtype=F64)
        fast = fast_render(a, b, ra, rb, torch.ones(1, 6, dtype=torch.bool), torch.zeros(6, dtype=torch.long), H, W)
        ref = ref_convex_hull(discs, H, W)
        assert (fast[0].numpy() != ref).sum() == 0

    def test_exception(self):
        a, b, ra, rb, vis = random_capsules(1, 6, 8, 8, seed=0)
        rows = torch.arange(8, dtype=F64) + 0.5
        with pytest.raises(ValueError, match="'b'"):
            capsule_row_spans(a, b[:, :3], ra, rb, vis, rows)
        with pytest.raises(ValueError, match="'rb'"):
            capsule_row_spans(a, b, ra, rb[:, :3], vis, rows)
        with pytest.raises(ValueError, match="'rows'"):
            capsule_row_spans(a, b, ra, rb, vis, rows[None])
        with pytest.raises(ValueError, match="'width'"):
            fill_row_spans(torch.zeros(1, 1, 2), torch.ones(1, 1, 2), 0)


class TestRenderSilhouettes:
    def test_smoke(self, walk, device, dtype):
        sk, body, pts = walk
        masks = render_silhouettes(pts[:4].to(device, dtype), body.to(device), torch.tensor([0.0, 90, 180, 270]),
                                   up=sk.up, height=sk.height())
        assert masks.shape == (4, 128, 128) and masks.dtype == torch.bool and masks.device.type == device.type
        assert (masks.flatten(1).sum(1) > 500).all()

    def test_matches_reference_end_to_end(self, walk):
        # real body, tiny image: projection + capsules + trunk hull against the per-pixel loop
        sk, body, pts = walk
        cam = Camera(image_size=(36, 30))
        az = torch.tensor([10.0, 100.0, 250.0])
        sel = pts[torch.tensor([0, 13, 27])]
        fast = render_silhouettes(sel, body, az, camera=cam, up=sk.up, height=sk.height()).numpy()
        a, b, ra, rb, vis = project_capsules(sel, body, az, camera=cam, up=sk.up, height=sk.height())
        ref, margin = ref_render(a.numpy(), b.numpy(), ra.numpy(), rb.numpy(), vis.numpy(), body.hull.numpy(),
                                 36, 30)
        assert (fast != ref).sum() <= 1 and ref.sum() > 100

    def test_radii_are_perspective(self, walk):
        sk, body, pts = walk
        cam = Camera()
        a, b, ra, rb, vis = project_capsules(pts[:2], body, torch.tensor([0.0, 90.0]), camera=cam, up=sk.up,
                                             height=sk.height())
        from torchsil.render.camera import project

        uv, depth = project(body.expand_points(pts[:2]), pts[:2, 0], torch.tensor([0.0, 90.0]), cam, sk.up,
                            sk.height())
        f = cam.fill * 128 * cam.distance
        assert torch.allclose(ra, body.radius_start * f / depth[:, body.start])
        assert torch.allclose(b, uv[:, body.end])
        assert vis.all()

    def test_float32_matches_float64(self, walk):
        sk, body, pts = walk
        g = torch.Generator().manual_seed(0)
        idx = torch.randint(0, pts.shape[0], (48,), generator=g)
        az = torch.rand(48, generator=g, dtype=F64) * 360
        m64 = render_silhouettes(pts[idx], body, az, up=sk.up, height=sk.height())
        m32 = render_silhouettes(pts[idx].float(), body, az.float(), up=sk.up, height=sk.height())
        agree = (m64 == m32).float().mean().item()
        assert agree > 0.999
        assert (m64 != m32).sum().item() <= 1e-3 * m64.sum().item()

    def test_azimuth_convention_on_masks(self, walk):
        # body rotated by +alpha about up (around the root) == camera at az - alpha
        sk, body, pts = walk
        sel = pts[torch.tensor([3, 11, 20, 30])]
        root = sel[:, :1]
        for alpha in (30.0, 90.0, 200.0):
            rotated = rotate_about_up(sel, alpha, sk.up, root)
            az = torch.tensor([0.0, 45.0, 120.0, 300.0], dtype=F64)
            m1 = render_silhouettes(rotated, body, az, up=sk.up, height=sk.height())
            m2 = render_silhouettes(sel, body, az - alpha, up=sk.up, height=sk.height())
            assert (m1 != m2).sum().item() <= 2 and m1.sum() > 4000

    def test_mirror_symmetry(self):
        sk = planar_t_pose()
        body = body_model(sk)
        pts = body.expand_points(torch.cat((sk.rest_positions(), sk.end_site_rest_positions()))[None])
        pts = pts[:, : body.num_points].expand(2, -1, -1).contiguous()
        masks = render_silhouettes(pts, body, torch.tensor([0.0, 180.0]), up="y", height=sk.height())
        assert masks[0].sum() > 1500
        assert (masks[1] != masks[0].flip(-1)).sum().item() <= 2
        assert (masks[0] != masks[0].flip(-1)).sum().item() <= 2  # the pose itself is symmetric

    def test_chunks_and_determinism(self, walk):
        sk, body, pts = walk
        az = torch.arange(20, dtype=F64) * 17
        m1 = render_silhouettes(pts[:20], body, az, up=sk.up, height=sk.height(), chunk=256)
        m2 = render_silhouettes(pts[:20], body, az, up=sk.up, height=sk.height(), chunk=3, progress=True)
        m3 = render_silhouettes(pts[:20], body, az, up=sk.up, height=sk.height(), chunk=256)
        assert torch.equal(m1, m2) and torch.equal(m1, m3)

    def test_target_and_near_plane(self, walk):
        sk, body, pts = walk
        h = sk.height()
        cam = Camera(image_size=(64, 64))
        base = render_silhouettes(pts[:1], body, torch.zeros(1), camera=cam, up=sk.up, height=h)
        # looking at a point 0.2 h to the body's right (+x is image right at az 0) shifts it left
        shift = render_silhouettes(pts[:1], body, torch.zeros(1), camera=cam, up=sk.up, height=h,
                                   target=pts[:1, 0] + torch.tensor([0.2 * h, 0, 0], dtype=F64))
        col = lambda m: (m[0].float().sum(0) * torch.arange(64)).sum() / m[0].sum()  # noqa: E731
        assert col(base) - col(shift) == pytest.approx(0.2 * cam.fill * 64, abs=1.0)
        # a camera inside the body: capsules behind the near plane are dropped, nothing crashes
        close = Camera(image_size=(64, 64), distance=0.02)
        _, _, _, _, vis = project_capsules(pts[:1], body, torch.zeros(1), camera=close, up=sk.up, height=h)
        assert not vis.all()
        out = render_silhouettes(pts[:1], body, torch.zeros(1), camera=close, up=sk.up, height=h)
        assert out.shape == (1, 64, 64)

    def test_cpu_matches_device(self, walk, device):
        sk, body, pts = walk
        az = torch.arange(16, dtype=F64) * 22.5
        cpu = render_silhouettes(pts[:16].float(), body, az.float(), up=sk.up, height=sk.height())
        dev = render_silhouettes(pts[:16].float().to(device), body.to(device), az.float().to(device), up=sk.up,
                                 height=sk.height())
        assert (cpu != dev.cpu()).float().mean().item() < 1e-4

    def test_empty_inputs(self, walk):
        sk, body, pts = walk
        out = render_silhouettes(pts[:0], body, torch.zeros(0), up=sk.up, height=sk.height())
        assert out.shape == (0, 128, 128)
        none = BodyModel(torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long),
                         torch.zeros(0, dtype=F64), torch.zeros(0, dtype=F64), ())
        assert not render_silhouettes(pts[:2], none, torch.zeros(2), height=1.0).any()

    def test_exception(self, walk):
        sk, body, pts = walk
        az = torch.zeros(2)
        with pytest.raises(ValueError, match="'points'"):
            render_silhouettes(pts[:2, :5], body, az, height=1.0)
        with pytest.raises(ValueError, match="'azimuth_deg'"):
            render_silhouettes(pts[:2], body, torch.zeros(3), height=1.0)
        with pytest.raises(TypeError, match="'body'"):
            render_silhouettes(pts[:2], "body", az, height=1.0)
        with pytest.raises(ValueError, match="'height'"):
            render_silhouettes(pts[:2], body, az, height=-1.0)
        with pytest.raises(ValueError, match="'chunk'"):
            render_silhouettes(pts[:2], body, az, height=1.0, chunk=0)
        with pytest.raises(ValueError, match="'up'"):
            render_silhouettes(pts[:2], body, az, height=1.0, up="x")
        with pytest.raises(ValueError, match="'target'"):
            render_silhouettes(pts[:2], body, az, height=1.0, target=torch.zeros(2, 2, dtype=F64))
        with pytest.raises(TypeError, match="'camera'"):
            render_silhouettes(pts[:2], body, az, height=1.0, camera=(64, 64))
        with pytest.raises(TypeError, match="'points'"):
            render_silhouettes(pts[:2].long(), body, az, height=1.0)
