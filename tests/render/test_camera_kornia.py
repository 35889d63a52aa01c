"""torchsil.render.camera.project held to kornia's pinhole model (kornia.geometry.camera), in float64.

torchsil keeps its projection (ARCHITECTURE.md, "kornia"): kornia replaces only its last lines (the dot
products and the division) and needs a [B, 4, 4] extrinsic and a [3, 3] intrinsic built first, for the same
time (studies/kornia/bench_kornia.py). This test pins the mapping: kornia's image y is down, so the rotation's rows
are (right, -cam_up, forward) and the intrinsic has f on the diagonal and (W/2, H/2) as principal point.
"""
from __future__ import annotations

import pytest
import torch

kornia_camera = pytest.importorskip("kornia.geometry.camera")

from torchsil.render.camera import Camera, camera_frame, focal_length_px, project  # noqa: E402


@pytest.mark.parametrize("up", ["y", "z"])
def test_project_matches_kornia_pinhole(up):
    g = torch.Generator().manual_seed(0)
    B, P = 6, 50
    cam = Camera(image_size=(96, 64), distance=3.0, elevation_deg=20.0)
    pts = torch.randn(B, P, 3, generator=g, dtype=torch.float64) * 0.3
    target = torch.randn(B, 3, generator=g, dtype=torch.float64) * 0.1
    az = torch.tensor([0.0, 45.0, 90.0, 180.0, -135.0, 300.0], dtype=torch.float64)
    uv, depth = project(pts, target, az, cam, up, 1.7)

    centre, right, cam_up, forward = camera_frame(target, az, cam, up, 1.7)
    rot = torch.stack((right, -cam_up, forward), dim=-2)  # [B, 3, 3]
    ext = torch.eye(4, dtype=torch.float64).repeat(B, 1, 1)
    ext[:, :3, :3] = rot
    ext[:, :3, 3] = -(rot @ centre[..., None])[..., 0]
    f = focal_length_px(cam)
    H, W = cam.image_size
    K = torch.eye(4, dtype=torch.float64).repeat(B, 1, 1)
    K[:, 0, 0] = K[:, 1, 1] = f
    K[:, 0, 2], K[:, 1, 2] = W / 2, H / 2
    size = torch.full((B,), float(H), dtype=torch.float64)
    pinhole = kornia_camera.PinholeCamera(K, ext, size, size * W / H)
    got = pinhole.project(pts)  # [B, P, 2]: one camera per batch row
    torch.testing.assert_close(got, uv, atol=1e-10, rtol=0)
    pc = (pts - centre[:, None]) @ rot.transpose(-1, -2)
    torch.testing.assert_close(pc[..., 2], depth, atol=1e-12, rtol=0)
