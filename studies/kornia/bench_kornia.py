"""kornia against the hand-written code it could replace, both timed in the same run (ARCHITECTURE.md, "kornia").

For each candidate: the largest difference between the two (float64 unless said otherwise) and the time of
each, best of ``--repeats``, with the ratio kornia / torchsil (below 1: kornia is faster). Sizes are the ones
the package uses: a resampled clip (T · J matrices), one pose-vector encode (T tilts), a small batch, a render
chunk's projection, a 128 × 128 mask batch.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python studies/kornia/bench_kornia.py

The table and its reading: docs/studies/kornia.md (and ARCHITECTURE.md, "kornia").
"""
from __future__ import annotations

import argparse
import time

import cv2
import kornia
import numpy as np
import torch
import torch.nn.functional as F
from kornia.geometry import conversions as KC
from kornia.geometry.camera import project_points
from kornia.geometry.linalg import transform_points
from kornia.geometry.quaternion import Quaternion

from torchsil.mocap import rotations as R
from torchsil.render.camera import Camera, camera_frame, focal_length_px, project


def _best_ms(fn, repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def _row(name: str, diff: float, t_ours: float, t_kornia: float) -> None:
    print(f"{name:<34} max|diff| {diff:9.2e}   torchsil {t_ours:9.3f} ms   kornia {t_kornia:9.3f} ms   "
          f"ratio {t_kornia / t_ours:5.2f}")


def kornia_matrix_to_quat(M: torch.Tensor) -> torch.Tensor:
    """kornia's conversion with torchsil's sign rule (w >= 0) added, as a drop-in would need."""
    q = KC.rotation_matrix_to_quaternion(M)
    return torch.where(q[..., :1] < 0, -q, q)


def kornia_project(points, target, azimuth_deg, camera: Camera, up: str, height: float):
    """torchsil.render.camera.project through kornia: extrinsics [B, 4, 4], transform_points, project_points."""
    centre, right, cam_up, forward = camera_frame(target, azimuth_deg, camera, up, height)
    rot = torch.stack((right, -cam_up, forward), dim=-2)  # rows: image x (right), image y (down), depth
    ext = torch.eye(4, dtype=points.dtype).repeat(points.shape[0], 1, 1)
    ext[:, :3, :3] = rot
    ext[:, :3, 3] = -(rot @ centre[..., None])[..., 0]
    pc = transform_points(ext, points)  # [B, P, 3]
    f = focal_length_px(camera)
    H, W = camera.image_size
    K = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], dtype=points.dtype)
    return project_points(pc, K.expand(points.shape[0], 1, 3, 3)), pc[..., 2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed runs (the best is reported)")
    args = ap.parse_args()
    print(f"kornia {kornia.__version__}, torch {torch.__version__}, threads {torch.get_num_threads()}")
    g = torch.Generator().manual_seed(0)
    print("-- rotations (float64) --")
    for n, what in ((13_000, "1000-frame clip x 13 joints"), (1_000, "1000 frames"), (64, "64")):
        q = torch.randn(n, 4, generator=g, dtype=torch.float64)
        q = q / q.norm(dim=-1, keepdim=True)
        q = torch.where(q[:, :1] < 0, -q, q)
        M = R.quat_to_matrix(q)
        aa = R.matrix_to_axis_angle(M)
        print(f"N = {n} ({what})")
        for name, ours, theirs, x in (("quat_to_matrix", R.quat_to_matrix, KC.quaternion_to_rotation_matrix, q),
                                      ("matrix_to_quat (+ w >= 0)", R.matrix_to_quat, kornia_matrix_to_quat, M),
                                      ("axis_angle_to_matrix", R.axis_angle_to_matrix,
                                       KC.axis_angle_to_rotation_matrix, aa),
                                      ("matrix_to_axis_angle", R.matrix_to_axis_angle,
                                       KC.rotation_matrix_to_axis_angle, M)):
            diff = float((ours(x) - theirs(x)).abs().max())
            _row("  " + name, diff, _best_ms(lambda: ours(x), args.repeats), _best_ms(lambda: theirs(x), args.repeats))
        q1 = torch.randn(n, 4, generator=g, dtype=torch.float64)
        q1 = q1 / q1.norm(dim=-1, keepdim=True)
        t = torch.rand(n, generator=g, dtype=torch.float64)
        ours = lambda: R.quat_slerp(q, q1, t)  # noqa: E731
        theirs = lambda: Quaternion(q).slerp(Quaternion(q1), t).data  # noqa: E731
        a, b = ours(), theirs()
        diff = float(torch.minimum((a - b).abs().amax(-1), (a + b).abs().amax(-1)).max())  # q and -q: one rotation
        _row("  quat_slerp (Quaternion.slerp)", diff, _best_ms(ours, args.repeats), _best_ms(theirs, args.repeats))

    print("-- camera projection (float64; B views x P points) --")
    cam = Camera()
    for B, P in ((256, 400), (8, 400)):
        pts = torch.randn(B, P, 3, generator=g, dtype=torch.float64) * 0.3
        target = torch.zeros(B, 3, dtype=torch.float64)
        az = torch.rand(B, generator=g, dtype=torch.float64) * 360
        uv, d = project(pts, target, az, cam, "y", 1.0)
        uvk, dk = kornia_project(pts, target, az, cam, "y", 1.0)
        diff = float(max((uv - uvk).abs().max(), (d - dk).abs().max()))
        _row(f"  project B={B} P={P}", diff, _best_ms(lambda: project(pts, target, az, cam, "y", 1.0), args.repeats),
             _best_ms(lambda: kornia_project(pts, target, az, cam, "y", 1.0), args.repeats))

    print("-- masks (float32, B x 128 x 128) --")
    B = 64
    yy, xx = torch.meshgrid(torch.arange(128.0), torch.arange(128.0), indexing="ij")
    blobs = torch.zeros(B, 128, 128, dtype=torch.bool)
    for b in range(B):  # a body-like blob and a few specks per mask
        cx, cy = 40 + torch.rand(2, generator=g) * 48
        blobs[b] = ((xx - cx) / 14) ** 2 + ((yy - cy) / 40) ** 2 < 1
        for _ in range(3):
            sx, sy = (torch.rand(2, generator=g) * 124).long()
            blobs[b, sy:sy + 3, sx:sx + 3] = True
    x = (~blobs).float()[:, None]
    for k in (3, 5):  # render/corrupt.py's two dilations (_ragged: 3 x 3, _holes: 5 x 5)
        kernel = torch.ones(k, k)
        ours = lambda: F.max_pool2d(x, k, stride=1, padding=k // 2)  # noqa: E731
        theirs = lambda: kornia.morphology.dilation(x, kernel, border_type="constant", border_value=0.0)  # noqa: E731
        _row(f"  {k}x{k} dilation (max_pool2d)", float((ours() - theirs()).abs().max()),
             _best_ms(ours, args.repeats), _best_ms(theirs, args.repeats))
    Bc = 8  # kornia's connected components take seconds per batch: 8 masks, timed once
    m8 = blobs[:Bc].numpy().astype(np.uint8)
    cv_cc = lambda: [cv2.connectedComponents(m, connectivity=8)[0] for m in m8]  # noqa: E731
    k_cc = lambda: kornia.contrib.connected_components(blobs[:Bc].float()[:, None], num_iterations=200)  # noqa: E731
    n_cv = cv_cc()
    labels = k_cc()
    n_k = [len(torch.unique(labels[b])) for b in range(Bc)]  # background 0 counts once in both
    print(f"  connected components ({Bc} masks): component counts agree on "
          f"{sum(a == b for a, b in zip(n_cv, n_k))}/{Bc} (kornia: iterated max-pooling, 200 iterations)")
    _row("  connected components (cv2)", 0.0, _best_ms(cv_cc, args.repeats), _best_ms(k_cc, 1))


if __name__ == "__main__":
    main()
