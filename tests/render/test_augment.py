"""Silhouette augmentation: kornia against OpenCV, what each step may change, seeding, purity, checks."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from torchsil.render.augment import REAL_MASKS, AugmentPolicy, augment_silhouettes, disc_kernel


@pytest.fixture(scope="module")
def masks() -> torch.Tensor:
    from torchsil.mocap.deepmimic import load_deepmimic
    from torchsil.render.body import body_model, body_points
    from torchsil.render.silhouettes import render_silhouettes, standing_centre

    m = load_deepmimic("humanoid3d_walk")
    body = body_model(m.skeleton)
    pts = body_points(m)[torch.arange(12) * 3]
    az = torch.arange(12, dtype=torch.float64) * 30.0
    return render_silhouettes(pts, body, az, up=m.skeleton.up, height=body.stature,
                              target=standing_centre(pts, body, m.skeleton.up))


def band(m: torch.Tensor, r: int) -> torch.Tensor:
    """Pixels within r of the outline (a loop-free reference with OpenCV)."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    out = [cv2.dilate(x.numpy().astype(np.uint8), k) & ~cv2.erode(x.numpy().astype(np.uint8), k).astype(bool)
           for x in m]
    return torch.from_numpy(np.stack(out).astype(bool))


class TestKornia:
    def test_blur_matches_opencv(self, masks):
        from kornia.filters import gaussian_blur2d

        x = masks[:4].float()[:, None]
        sigma = torch.tensor([0.5, 1.0, 1.7, 2.5])
        k = 2 * math.ceil(3 * float(sigma.max())) + 1
        got = gaussian_blur2d(x, (k, k), sigma[:, None].expand(4, 2).contiguous())[:, 0]
        for i in range(4):
            want = cv2.GaussianBlur(x[i, 0].numpy(), (k, k), float(sigma[i]), borderType=cv2.BORDER_REFLECT_101)
            np.testing.assert_allclose(got[i].numpy(), want, atol=1e-5)

    @pytest.mark.parametrize("radius", [1, 2, 3])
    def test_morphology_matches_opencv(self, masks, radius):
        from kornia.morphology import dilation, erosion

        x = masks[:4].float()[:, None]
        kern = disc_kernel(radius)
        se = kern.numpy().astype(np.uint8)
        for op, ref in ((dilation, cv2.dilate), (erosion, cv2.erode)):
            got = op(x, kern)[:, 0] > 0.5
            want = np.stack([ref(m.numpy().astype(np.uint8), se) > 0 for m in masks[:4]])
            assert np.array_equal(got.numpy(), want), (op.__name__, radius)

    def test_disc_kernel(self):
        k = disc_kernel(2)
        assert k.shape == (5, 5) and int(k.sum()) == 13 and k[2, 2] == 1 and k[0, 0] == 0


class TestAugment:
    def test_off_is_a_copy(self, masks):
        out = augment_silhouettes(masks, AugmentPolicy(), seed=0)
        assert torch.equal(out, masks) and out.data_ptr() != masks.data_ptr()

    def test_reproducible_and_pure(self, masks):
        before = masks.clone()
        a = augment_silhouettes(masks, REAL_MASKS, seed=5)
        b = augment_silhouettes(masks, REAL_MASKS, seed=5)
        c = augment_silhouettes(masks, REAL_MASKS, seed=6)
        assert torch.equal(a, b) and not torch.equal(a, c) and torch.equal(masks, before)
        assert a.dtype == torch.bool and a.shape == masks.shape

    def test_each_step_acts_where_it_should(self, masks):
        area = masks.flatten(1).sum(1)
        rows = torch.arange(masks.shape[1])[None, :, None].expand_as(masks)
        bottom = torch.where(masks.any(-1), torch.arange(masks.shape[1]), -1).amax(1)
        top = torch.where(masks.any(-1), torch.arange(masks.shape[1]), masks.shape[1]).amin(1)
        tall = (bottom - top + 1)[:, None, None]
        # shadow: only adds, and only near the ground line
        out = augment_silhouettes(masks, AugmentPolicy(p_shadow=1.0, shadow_strength=0.2), seed=0)
        added = out & ~masks
        assert not (masks & ~out).any() and added.any()
        assert (rows[added] >= (bottom[:, None, None] - 0.25 * tall).expand_as(masks)[added]).all()
        # feet: only removes, only the bottom rows (at most feet_fraction of the height, plus one row)
        out = augment_silhouettes(masks, AugmentPolicy(p_feet=1.0, feet_fraction=0.1), seed=0)
        gone = masks & ~out
        assert not (out & ~masks).any() and gone.any()
        assert (rows[gone] >= (bottom[:, None, None] - 0.1 * tall - 1).expand_as(masks)[gone]).all()
        # blur: changes only within a few sigma of the outline
        out = augment_silhouettes(masks, AugmentPolicy(p_blur=1.0, blur_sigma=1.5, edge_noise=0.3), seed=0)
        assert (out ^ masks).any() and not ((out ^ masks) & ~band(masks, 7)).any()  # kernel radius 5, square
        # morphology: each mask eroded (a subset) or dilated (a superset), by a disc of radius <= 2
        out = augment_silhouettes(masks, AugmentPolicy(p_morph=1.0, morph_radius=2), seed=0)
        for o, m in zip(out, masks):
            assert bool((o <= m).all()) or bool((o >= m).all())
        assert not ((out ^ masks) & ~band(masks, 2)).any()
        assert {bool((o < m).any()) for o, m in zip(out, masks)} == {True, False}  # both kinds happen
        # holes: only removes, at most holes_strength of the area
        out = augment_silhouettes(masks, AugmentPolicy(p_holes=1.0, holes_strength=0.05), seed=0)
        assert not (out & ~masks).any() and ((masks & ~out).flatten(1).sum(1) <= 0.05 * area + 1).all()
        # ragged: near the outline
        out = augment_silhouettes(masks, AugmentPolicy(p_ragged=1.0, ragged_strength=0.05), seed=0)
        assert (out ^ masks).any() and ((out ^ masks).flatten(1).sum(1) <= 0.05 * area + 1).all()

    def test_probability_selects_masks(self, masks):
        big = masks.repeat(10, 1, 1)
        out = augment_silhouettes(big, AugmentPolicy(p_morph=0.3), seed=1)
        changed = (out ^ big).flatten(1).any(1).double().mean()
        assert 0.15 < float(changed) < 0.45

    def test_uint8_and_empty(self, masks):
        out = augment_silhouettes(masks.to(torch.uint8), REAL_MASKS, seed=0)
        assert out.dtype == torch.uint8 and torch.equal(out.bool(), augment_silhouettes(masks, REAL_MASKS, seed=0))
        assert augment_silhouettes(masks[:0], REAL_MASKS, seed=0).shape == (0,) + masks.shape[1:]
        empty = torch.zeros(3, 32, 32, dtype=torch.bool)
        assert not augment_silhouettes(empty, AugmentPolicy(p_blur=1.0, p_morph=1.0, p_feet=1.0), seed=0).any()

    def test_same_on_every_device(self, masks, device):
        cpu = augment_silhouettes(masks, REAL_MASKS, seed=3)
        dev = augment_silhouettes(masks.to(device), REAL_MASKS, seed=3)
        assert dev.device.type == device.type
        if device.type == "cpu":
            assert torch.equal(dev, cpu)
        else:  # float blur on another device may flip a pixel at the threshold
            assert float((dev.cpu() ^ cpu).float().mean()) < 1e-3

    def test_exception(self, masks):
        with pytest.raises(ValueError, match="'masks'"):
            augment_silhouettes(masks[0], REAL_MASKS, seed=0)
        with pytest.raises(TypeError, match="'masks'"):
            augment_silhouettes(masks.float(), REAL_MASKS, seed=0)
        with pytest.raises(TypeError, match="'policy'"):
            augment_silhouettes(masks, {"p_blur": 1.0}, seed=0)
        with pytest.raises(ValueError, match="'p_blur'"):
            AugmentPolicy(p_blur=1.5)
        with pytest.raises(ValueError, match="'morph_radius'"):
            AugmentPolicy(morph_radius=0)
