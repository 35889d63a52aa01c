"""Body shapes and outfits: sampling, the plain default, every real skeleton, pushed virtual points, checks."""
from __future__ import annotations

from dataclasses import fields

import cv2
import numpy as np
import pytest
import torch

from torchsil.render.body import RADII, body_model, body_points
from torchsil.render.camera import Camera
from torchsil.render.silhouettes import render_silhouettes, standing_centre
from torchsil.render.variation import BAGS, HAIR, BodyShape, Outfit, sample_body_shape, sample_outfit

F64 = torch.float64
BVH_FILES = ["cmu_131_03_start_hop_stop", "cmu_141_16_wave_hello", "cmu_walk_trial_unidentified",
             "games105_idle", "games105_run_forward", "games105_walk_forward", "sfu_0005_Walking001"]  # as test_body
_CACHE: dict[str, object] = {}


def load(name: str, shared):
    if name not in _CACHE:
        if name == "deepmimic_walk":
            from torchsil.mocap.deepmimic import load_deepmimic

            _CACHE[name] = load_deepmimic("humanoid3d_walk")
        else:
            from torchsil.mocap.bvh import load_bvh

            _CACHE[name] = load_bvh(shared / "mocap" / f"{name}.bvh")
    return _CACHE[name]
OUTFITS = [Outfit(legwear="skirt", hem=0.5), Outfit(legwear="skirt", hem=1.0, flare=0.1), Outfit(legwear="loose"),
           Outfit(coat=0.7), Outfit(hair="long"), Outfit(hair="bun"), Outfit(hair="ponytail"),
           Outfit(bag="handbag", bag_side="left"), Outfit(bag="shoulder_bag"), Outfit(bag="backpack"),
           Outfit(ease=0.02, shoes=0.01)]


@pytest.fixture(params=BVH_FILES + ["deepmimic_walk"])
def motion(request):
    if request.param == "deepmimic_walk":
        return load(request.param, None)
    return load(request.param, request.getfixturevalue("shared_data"))


def render(motion, body, idx, az):
    pts = body_points(motion)[idx]
    sk = motion.skeleton
    return render_silhouettes(pts, body, az, camera=Camera(), up=sk.up, height=body.stature,
                              target=standing_centre(pts, body, sk.up))


def rest_points(sk):
    return torch.cat((sk.rest_positions(), sk.end_site_rest_positions()))[None].to(F64)


class TestSampling:
    def test_smoke(self):
        shapes = [sample_body_shape(torch.Generator().manual_seed(s)) for s in range(200)]
        g = np.array([s.girth for s in shapes])
        assert 0.85 <= g.min() and g.max() <= 1.35 and g.std() > 0.05
        assert all(0.9 <= s.height <= 1.1 and 0.9 <= s.shoulders <= 1.1 for s in shapes)
        limbs = np.array([s.limbs for s in shapes])
        assert np.corrcoef(g, limbs)[0, 1] > 0.5  # thick trunks go with thick limbs
        outfits = [sample_outfit(torch.Generator().manual_seed(s)) for s in range(400)]
        assert {o.hair for o in outfits} == set(HAIR) and {o.bag for o in outfits} == set(BAGS)
        assert 0.15 < np.mean([o.legwear == "skirt" for o in outfits]) < 0.35
        ease, shoes = np.array([o.ease for o in outfits]), np.array([o.shoes for o in outfits])
        assert 0.005 <= ease.min() and ease.max() <= 0.025 and ease.std() > 0.004
        assert 0.004 <= shoes.min() and shoes.max() <= 0.012 and shoes.std() > 0.001
        assert not any(o.is_plain() for o in outfits)  # everyone sampled wears clothes

    def test_reproducible(self):
        a = sample_body_shape(torch.Generator().manual_seed(3)), sample_outfit(torch.Generator().manual_seed(3))
        b = sample_body_shape(torch.Generator().manual_seed(3)), sample_outfit(torch.Generator().manual_seed(3))
        assert a == b
        assert sample_body_shape(torch.Generator().manual_seed(4)) != a[0]

    def test_exception(self):
        with pytest.raises(TypeError, match="'generator'"):
            sample_body_shape(0)
        with pytest.raises(ValueError, match="'p_skirt' \\+ 'p_loose'"):
            sample_outfit(torch.Generator(), p_skirt=0.8, p_loose=0.5)
        with pytest.raises(ValueError, match="'girth'"):
            BodyShape(girth=3.0)
        with pytest.raises(ValueError, match="'legwear'"):
            Outfit(legwear="kilt")
        with pytest.raises(ValueError, match="'hem'"):
            Outfit(hem=0.0)
        sk = load("deepmimic_walk", None).skeleton
        with pytest.raises(TypeError, match="'shape'"):
            body_model(sk, shape={"girth": 1.2})
        with pytest.raises(TypeError, match="'outfit'"):
            body_model(sk, outfit="skirt")


class TestShapedBody:
    def test_default_is_the_plain_body(self):
        sk = load("deepmimic_walk", None).skeleton
        plain = body_model(sk)
        same = body_model(sk, shape=BodyShape(), outfit=Outfit())
        for f in fields(plain):
            a, b = getattr(plain, f.name), getattr(same, f.name)
            assert (torch.equal(a, b) if isinstance(a, torch.Tensor) else a == b), f.name
        assert plain.virtual_push is None

    def test_shape_scales_parts(self):
        sk = load("deepmimic_walk", None).skeleton
        h = sk.height()
        plain = body_model(sk)
        s = BodyShape(height=1.05, girth=1.2, limbs=1.1, shoulders=1.08, hips=1.15, head=0.95)
        body = body_model(sk, shape=s)
        assert torch.equal(body.start, plain.start) and body.kinds == plain.kinds
        assert body.stature == plain.stature and body.centre_drop == plain.centre_drop  # framing unchanged

        def rmax(b, kind):
            return max(float(r) for r, k in zip(b.radius_start, b.kinds) if k == kind)

        assert rmax(body, "thigh") == pytest.approx(RADII["thigh"][0] * 1.1 / 1.05 * h)
        assert rmax(body, "head") == pytest.approx(plain.radius_start[plain.kinds.index("head")] * 0.95 / 1.05)
        # wider hips and shoulders: wider trunk seen from the front
        pts = body_points(load("deepmimic_walk", None))[:1]
        wide = {n: render_silhouettes(pts, b, torch.tensor([90.0], dtype=F64), up=sk.up, height=b.stature,
                                      target=standing_centre(pts, b, sk.up))[0]
                for n, b in (("plain", plain), ("wide", body_model(sk, shape=BodyShape(hips=1.3, shoulders=1.1))))}
        assert int(wide["wide"].sum()) > int(wide["plain"].sum())
        assert int(wide["wide"].sum(1).max()) > int(wide["plain"].sum(1).max())

    def test_ease_and_shoes_widen_clothed_parts(self):
        sk = load("deepmimic_walk", None).skeleton
        h = sk.height()
        plain = body_model(sk)
        body = body_model(sk, outfit=Outfit(ease=0.02, shoes=0.01))
        assert torch.equal(body.start, plain.start) and body.kinds == plain.kinds
        for k, (rp, rb) in enumerate(zip(plain.radius_start.tolist(), body.radius_start.tolist())):
            kind = body.kinds[k]
            add = 0.02 if kind in ("thigh", "shin", "upper_arm", "forearm", "torso", "pelvis") else (
                0.01 if kind == "foot" else None)
            if add is not None:
                assert rb == pytest.approx(rp + add * h), kind
            elif kind in ("head", "neck", "hand"):
                assert rb == pytest.approx(rp), kind
        with pytest.raises(ValueError, match="'ease'"):
            Outfit(ease=0.1)
        with pytest.raises(ValueError, match="'shoes'"):
            Outfit(shoes=-0.01)

    def test_outfits_on_every_skeleton(self, motion):
        sk = motion.skeleton
        plain = body_model(sk)
        idx = torch.linspace(0, motion.num_frames - 1, 6).long()
        az = torch.tensor([0.0, 45.0, 90.0, 135.0, 200.0, 300.0], dtype=F64)
        base = render(motion, plain, idx, az)
        H = base.shape[1]
        for outfit in OUTFITS:
            body = body_model(sk, outfit=outfit)
            masks = render(motion, body, idx, az)
            # clothes only add: the plain body is inside, the clothed one is one piece and still in the image
            assert not (base & ~masks).any(), outfit
            assert masks.flatten(1).sum(1).double().mean() > base.flatten(1).sum(1).double().mean(), outfit
            for m in masks:
                n = cv2.connectedComponents(m.numpy().astype(np.uint8), connectivity=8)[0] - 1
                assert n == 1, (outfit, n)
            assert not (masks[:, 0].any() or masks[:, -1].any()), outfit
            added = masks & ~base
            rows = torch.arange(H)[None, :, None].expand_as(added)
            if outfit.hair != "none":  # hair: in the top third of the body
                top = torch.where(base.any(-1), torch.arange(H), H).amin(1)
                bottom = torch.where(base.any(-1), torch.arange(H), -1).amax(1)
                lim = (top + 0.4 * (bottom - top)).long()
                assert (rows[added] <= lim[:, None, None].expand_as(added)[added]).all(), outfit

    def test_sampled_people_on_every_skeleton(self, motion):
        sk = motion.skeleton
        idx = torch.linspace(0, motion.num_frames - 1, 4).long()
        az = torch.tensor([0.0, 60.0, 150.0, 270.0], dtype=F64)
        for seed in range(4):
            g = torch.Generator().manual_seed(seed)
            body = body_model(sk, shape=sample_body_shape(g), outfit=sample_outfit(g))
            masks = render(motion, body, idx, az)
            for m in masks:
                n = cv2.connectedComponents(m.numpy().astype(np.uint8), connectivity=8)[0] - 1
                assert n == 1, (seed, n)
            assert not (masks[:, 0].any() or masks[:, -1].any() or masks[:, :, 0].any() or masks[:, :, -1].any())

    def test_pushed_points_lie_behind(self, motion):
        sk = motion.skeleton
        rest = rest_points(sk)
        plain = body_model(sk)
        up = {"y": 1, "z": 2}[sk.up]
        # forward: the way the toes point (mean horizontal offset of the lowest points from their parents)
        low = torch.topk(-rest[0, :, up], 2).indices
        par = [list(sk.parents) + list(sk.end_sites)][0]
        fwd = sum(rest[0, int(i)] - rest[0, par[int(i)]] for i in low)
        fwd[up] = 0
        for outfit in (Outfit(bag="backpack"), Outfit(hair="bun"), Outfit(hair="ponytail")):
            body = body_model(sk, outfit=outfit)
            p = body.expand_points(rest)[0]
            kind = "bag" if outfit.bag != "none" else "hair"
            s = [i for i, k in enumerate(body.kinds) if k == kind]
            ends = torch.cat((body.start[s], body.end[s]))
            head_mid = plain.expand_points(rest)[0][plain.start[plain.kinds.index("head")]]
            ref = p[int(plain.start[plain.kinds.index("torso")])] if kind == "bag" else head_mid
            off = p[ends] - ref
            assert bool(((off @ fwd) < 0).all()), (outfit, (off @ fwd).tolist())

    def test_push_matches_reference(self):
        m = load("deepmimic_walk", None)
        body = body_model(m.skeleton, outfit=Outfit(hair="long", bag="backpack"))
        pts = body_points(m)[:5].to(F64)
        got = body.expand_points(pts)
        P = body.num_points
        assert (body.virtual_push != 0).sum() == 4  # two hair ends, two backpack ends
        for b in range(pts.shape[0]):
            for v in range(body.virtual_index.shape[0]):
                want = sum(float(w) * pts[b, int(i)] for i, w in zip(body.virtual_index[v], body.virtual_weight[v]))
                want = want.numpy()
                if float(body.virtual_push[v]) != 0:  # unpushed points carry a dummy (0, 0, 0, 0) frame
                    a, bb, c, d = (pts[b, int(i)].numpy() for i in body.virtual_push_index[v])
                    n = np.cross(bb - a, d - c)
                    want = want + float(body.virtual_push[v]) * n / np.linalg.norm(n)
                np.testing.assert_allclose(got[b, P + v].numpy(), want, atol=1e-12)

    def test_device(self, device):
        m = load("deepmimic_walk", None)
        body = body_model(m.skeleton, shape=BodyShape(girth=1.2), outfit=Outfit(coat=0.5, bag="backpack"))
        pts = body_points(m)[:4]
        az = torch.zeros(4, dtype=F64)
        cpu = render_silhouettes(pts, body, az, up=m.skeleton.up, height=body.stature)
        dev = render_silhouettes(pts.to(device), body.to(device), az.to(device), up=m.skeleton.up,
                                 height=body.stature)
        assert dev.device.type == device.type and torch.equal(dev.cpu(), cpu)
