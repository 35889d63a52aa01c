"""Camera: hand-computed pinhole projections, the azimuth convention, elevation, argument checks."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.render.camera import Camera, camera_frame, focal_length_px, horizontal_axes, project


def rotate_about_up(points: torch.Tensor, alpha_deg: float, up: str, centre: torch.Tensor) -> torch.Tensor:
    """Right-handed rotation by alpha about the vertical axis through ``centre`` (a -> cos a + sin b)."""
    ia, ib, _ = horizontal_axes(up)
    al = math.radians(alpha_deg)
    rel = points - centre
    out = rel.clone()
    out[..., ia] = math.cos(al) * rel[..., ia] - math.sin(al) * rel[..., ib]
    out[..., ib] = math.sin(al) * rel[..., ia] + math.cos(al) * rel[..., ib]
    return out + centre


class TestCamera:
    def test_smoke(self, device, dtype):
        pts = torch.randn(3, 5, 3, device=device, dtype=dtype) * 0.3
        uv, depth = project(pts, torch.zeros(3, 3, device=device, dtype=dtype), torch.zeros(3, device=device),
                            Camera(), "y", 1.0)
        assert uv.shape == (3, 5, 2) and depth.shape == (3, 5)
        assert uv.dtype == dtype and uv.device.type == device.type

    def test_pinhole_by_hand_y_up(self, dtype):
        # az = 0, el = 0, y-up: camera at target + d z, looking along -z; right = +x, image up = +y
        cam = Camera(image_size=(100, 80), distance=3.0, fill=0.5)
        height = 2.0
        f = 0.5 * 100 * 3.0
        assert focal_length_px(cam) == pytest.approx(f)
        target = torch.tensor([[1.0, 2.0, -1.0]], dtype=dtype)
        p = torch.tensor([[[1.3, 2.5, -0.8]]], dtype=dtype)
        uv, depth = project(p, target, torch.zeros(1), cam, "y", height)
        d = 3.0 * height
        z_c = d - 0.2
        assert depth.item() == pytest.approx(z_c)
        assert uv[0, 0, 0].item() == pytest.approx(40 + f * 0.3 / z_c)
        assert uv[0, 0, 1].item() == pytest.approx(50 - f * 0.5 / z_c)

    def test_pinhole_by_hand_az90_and_z_up(self):
        f64 = torch.float64
        cam = Camera(image_size=(64, 64), distance=4.0, fill=0.8)
        f = 0.8 * 64 * 4.0
        p = torch.tensor([[[0.2, 0.1, 0.3]]], dtype=f64)
        zero = torch.zeros(1, 3, dtype=f64)
        # y-up, az = 90: camera at +x (b = x), looking along -x; right = forward x up = (-x) x y = -z
        uv, depth = project(p, zero, torch.tensor([90.0]), cam, "y", 1.0)
        assert depth.item() == pytest.approx(4.0 - 0.2)
        assert uv[0, 0, 0].item() == pytest.approx(32 + f * (-0.3) / 3.8)
        assert uv[0, 0, 1].item() == pytest.approx(32 - f * 0.1 / 3.8)
        # z-up, az = 0: camera at +x (a = x), looking along -x; right = (-x) x z = +y; image up = z
        uv, depth = project(p, zero, torch.tensor([0.0]), cam, "z", 1.0)
        assert depth.item() == pytest.approx(3.8)
        assert uv[0, 0, 0].item() == pytest.approx(32 + f * 0.1 / 3.8)
        assert uv[0, 0, 1].item() == pytest.approx(32 - f * 0.3 / 3.8)

    def test_feature_elevation(self):
        f64 = torch.float64
        cam = Camera(elevation_deg=30.0)
        centre, right, cam_up, forward = camera_frame(torch.zeros(1, 3, dtype=f64), torch.zeros(1), cam, "y", 2.0)
        assert centre[0].tolist() == pytest.approx([0.0, 8.0 * 0.5, 8.0 * math.cos(math.radians(30))])
        frame = torch.stack((right[0], cam_up[0], forward[0]))
        assert torch.allclose(frame @ frame.T, torch.eye(3, dtype=f64), atol=1e-12)
        assert cam_up[0, 1] > 0  # image up still points up
        # the target projects to the image centre at every azimuth and elevation
        uv, _ = project(torch.zeros(4, 1, 3, dtype=f64), torch.zeros(4, 3, dtype=f64),
                        torch.tensor([0.0, 33.0, 180.0, 271.0]), cam, "z", 1.0)
        assert torch.allclose(uv, torch.full_like(uv, 64.0), atol=1e-9)

    def test_fill(self):
        # a body of height h standing at the target spans fill * H pixels
        cam = Camera(image_size=(120, 90), fill=0.75)
        pts = torch.tensor([[[0.0, -0.9, 0.0], [0.0, 0.9, 0.0]]], dtype=torch.float64)
        uv, _ = project(pts, torch.zeros(1, 3, dtype=torch.float64), torch.tensor([17.0]), cam, "y", 1.8)
        assert (uv[0, 0, 1] - uv[0, 1, 1]).item() == pytest.approx(0.75 * 120)

    @pytest.mark.parametrize("up", ["y", "z"])
    def test_azimuth_convention(self, up):
        # rotating the body by +alpha about 'up' equals moving the camera from az to az - alpha
        g = torch.Generator().manual_seed(0)
        pts = torch.randn(1, 20, 3, generator=g, dtype=torch.float64) * 0.4
        target = torch.tensor([[0.1, -0.2, 0.3]], dtype=torch.float64)
        for alpha in (15.0, 90.0, 200.0, -70.0):
            for az in (0.0, 45.0, 300.0):
                rotated = rotate_about_up(pts, alpha, up, target)
                uv1, d1 = project(rotated, target, torch.tensor([az]), Camera(), up, 1.7)
                uv2, d2 = project(pts, target, torch.tensor([az - alpha]), Camera(), up, 1.7)
                assert torch.allclose(uv1, uv2, atol=1e-9) and torch.allclose(d1, d2, atol=1e-12)

    def test_exception(self):
        f64 = torch.float64
        pts, tgt, az = torch.zeros(2, 4, 3, dtype=f64), torch.zeros(2, 3, dtype=f64), torch.zeros(2)
        with pytest.raises(ValueError, match="'points'"):
            project(torch.zeros(2, 4, 2, dtype=f64), tgt, az, Camera(), "y", 1.0)
        with pytest.raises(ValueError, match="'target'"):
            project(pts, torch.zeros(3, 3, dtype=f64), az, Camera(), "y", 1.0)
        with pytest.raises(ValueError, match="'azimuth_deg'"):
            project(pts, tgt, torch.zeros(3), Camera(), "y", 1.0)
        with pytest.raises(ValueError, match="'up'"):
            project(pts, tgt, az, Camera(), "x", 1.0)
        with pytest.raises(ValueError, match="'height'"):
            project(pts, tgt, az, Camera(), "y", 0.0)
        with pytest.raises(TypeError, match="'camera'"):
            project(pts, tgt, az, (128, 128), "y", 1.0)
        with pytest.raises(TypeError, match="'points'"):
            project(torch.zeros(2, 4, 3, dtype=torch.long), tgt, az, Camera(), "y", 1.0)
        with pytest.raises(ValueError, match="'elevation_deg'"):
            Camera(elevation_deg=90.0)
        with pytest.raises(ValueError, match="'distance'"):
            Camera(distance=0.0)
        with pytest.raises(ValueError, match="'fill'"):
            Camera(fill=-1.0)
        with pytest.raises(ValueError, match="'image_size'"):
            Camera(image_size=(128,))
        with pytest.raises(ValueError, match=r"'image_size\[1\]'"):
            Camera(image_size=(128, 0))
