"""Corruptions: requested area fraction, where each mode acts, reproducibility, no in-place change, checks."""
from __future__ import annotations

import pytest
import torch

from torchsil.render.body import body_model, body_points
from torchsil.render.corrupt import MODES, corrupt_silhouettes
from torchsil.render.silhouettes import render_silhouettes, standing_centre


@pytest.fixture(scope="module")
def masks():
    from torchsil.mocap.deepmimic import load_deepmimic

    m = load_deepmimic("humanoid3d_walk")
    body = body_model(m.skeleton)
    pts = body_points(m)[torch.arange(0, 36, 3)]
    az = torch.arange(12, dtype=torch.float64) * 30.0
    return render_silhouettes(pts, body, az, height=body.stature, target=standing_centre(pts, body, "y"))


def ref_changed_fraction(clean, out):
    """Per mask, changed pixels / clean body pixels, by a loop."""
    return [float((c ^ o).sum()) / float(c.sum()) for c, o in zip(clean, out)]


class TestCorrupt:
    def test_smoke(self, masks, device):
        out = corrupt_silhouettes(masks.to(device), "holes", 0.2, seed=0)
        assert out.shape == masks.shape and out.dtype == torch.bool and out.device.type == device.type

    @pytest.mark.parametrize("mode", ["holes", "shadow", "ragged", "bar"])
    @pytest.mark.parametrize("strength", [0.05, 0.2, 0.5])
    def test_area_fraction(self, masks, mode, strength):
        out = corrupt_silhouettes(masks, mode, strength, seed=3)
        frac = ref_changed_fraction(masks, out)
        for f, a in zip(frac, masks.flatten(1).sum(1).tolist()):
            assert abs(f - strength) <= 0.6 / a + 1e-9, (mode, strength, frac)  # round(strength * A) pixels

    def test_where_each_mode_acts(self, masks):
        holes = corrupt_silhouettes(masks, "holes", 0.2, seed=1)
        assert not (holes & ~masks).any()  # only removes
        # holes are inside: most removed pixels have body on both sides along the row or the column
        removed = masks & ~holes
        left = torch.cummax(masks.int(), dim=2).values.bool()
        right = torch.cummax(masks.flip(2).int(), dim=2).values.flip(2).bool()
        assert ((removed & left & right).sum() / removed.sum()) > 0.9
        shadow = corrupt_silhouettes(masks, "shadow", 0.2, seed=1)
        added = shadow & ~masks
        assert not (masks & ~shadow).any() and added.any()  # only adds
        rows = torch.arange(masks.shape[1])
        any_row = masks.any(-1)
        bottom = torch.where(any_row, rows, -1).amax(1)
        height = bottom - torch.where(any_row, rows, 10_000).amin(1)
        add_rows = torch.where(added.any(-1), rows, 10_000).amin(1)
        assert (add_rows >= bottom - 0.25 * height).all()  # at the feet
        bar = corrupt_silhouettes(masks, "bar", 0.2, seed=1)
        assert not (bar & ~masks).any()
        ragged = corrupt_silhouettes(masks, "ragged", 0.2, seed=1)
        assert (ragged & ~masks).any() and (masks & ~ragged).any()  # bites and bumps
        # ragged changes stay near the outline: within the reach of a bite / bump from a boundary pixel
        near = torch.nn.functional.max_pool2d(masks.float()[:, None], 33, 1, 16)[:, 0].bool() & \
            ~(-torch.nn.functional.max_pool2d(-masks.float()[:, None], 33, 1, 16)[:, 0]).bool()
        assert not ((ragged ^ masks) & ~near).any()

    def test_bar_is_a_band(self, masks):
        out = corrupt_silhouettes(masks[:1], "bar", 0.3, seed=7)
        removed = (masks[:1] & ~out)[0]
        # the removed pixels lie in one straight band: their distances to the best-fit line are small
        v, u = torch.nonzero(removed, as_tuple=True)
        pts = torch.stack((u.double(), v.double()), 1)
        pts = pts - pts.mean(0)
        evals = torch.linalg.eigvalsh(pts.T @ pts / len(pts))
        spread = torch.nonzero(masks[0], as_tuple=True)
        assert evals[0].sqrt() < 0.25 * max(float(spread[0].double().std()), float(spread[1].double().std()))

    def test_reproducible_and_pure(self, masks):
        before = masks.clone()
        for mode in MODES:
            a = corrupt_silhouettes(masks, mode, 0.3, seed=11)
            b = corrupt_silhouettes(masks, mode, 0.3, seed=11)
            assert torch.equal(a, b)
            assert torch.equal(masks, before)  # never in place
            if mode != "none":
                c = corrupt_silhouettes(masks, mode, 0.3, seed=12)
                assert not torch.equal(a, c)
        assert torch.equal(corrupt_silhouettes(masks, "none", 0.9, seed=0), masks)
        assert torch.equal(corrupt_silhouettes(masks, "holes", 0.0, seed=0), masks)

    def test_strength_grows_the_same_shapes(self, masks):
        # the same seed grows the same shapes: weaker corruption changes a subset of the stronger one
        for mode in ("holes", "shadow", "bar"):
            weak = corrupt_silhouettes(masks, mode, 0.1, seed=5) ^ masks
            strong = corrupt_silhouettes(masks, mode, 0.3, seed=5) ^ masks
            assert not (weak & ~strong).any(), mode

    def test_uint8_and_empty(self, masks):
        out = corrupt_silhouettes(masks.to(torch.uint8), "bar", 0.2, seed=0)
        assert out.dtype == torch.uint8 and torch.equal(out.bool(), corrupt_silhouettes(masks, "bar", 0.2, seed=0))
        empty = torch.zeros(2, 16, 16, dtype=torch.bool)
        for mode in MODES:
            assert not corrupt_silhouettes(empty, mode, 0.5, seed=0).any()

    def test_same_on_every_device(self, masks, device):
        for mode in MODES:
            cpu = corrupt_silhouettes(masks, mode, 0.25, seed=2)
            dev = corrupt_silhouettes(masks.to(device), mode, 0.25, seed=2).cpu()
            assert (cpu != dev).float().mean() < 1e-3, mode

    def test_exception(self, masks):
        with pytest.raises(ValueError, match="'mode'"):
            corrupt_silhouettes(masks, "blur", 0.2, seed=0)
        with pytest.raises(ValueError, match="'strength'"):
            corrupt_silhouettes(masks, "holes", 1.5, seed=0)
        with pytest.raises(TypeError, match="'strength'"):
            corrupt_silhouettes(masks, "holes", "0.2", seed=0)
        with pytest.raises(TypeError, match="'seed'"):
            corrupt_silhouettes(masks, "holes", 0.2, seed=0.5)
        with pytest.raises(ValueError, match="'masks'"):
            corrupt_silhouettes(masks[0], "holes", 0.2, seed=0)
        with pytest.raises(TypeError, match="'masks'"):
            corrupt_silhouettes(masks.float(), "holes", 0.2, seed=0)
