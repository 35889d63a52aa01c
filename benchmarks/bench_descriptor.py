"""Silhouette descriptor throughput: silhouettes per second from masks and from outline points, torch eager.

Run from the repository root:

    PYTHONPATH=. python benchmarks/bench_descriptor.py                  # 128x128 masks, N = 400, 1 and 2 threads
    PYTHONPATH=. python benchmarks/bench_descriptor.py --threads 1 2 4 --batch 128 --repeats 5
    PYTHONPATH=. python benchmarks/bench_descriptor.py --device cuda    # the same stages on a GPU

Masks are DeepMimic walk frames rendered by :mod:`torchsil.render.silhouettes` at 8 azimuths; the codebook (K = 100) is
fitted on them first. Each stage is timed ``--repeats`` times on one batch and the fastest run is reported
(the machine is shared, so the minimum is the least disturbed measurement). Stages:

* ``outline``: masks → outline points (OpenCV contours + arc-length resampling, a Python loop over masks);
* ``shape context``: points → [B, N, 60] histograms;
* ``soft histogram``: histograms → z [B, 100];
* ``descriptor (points)``: the two together, ``SilhouetteDescriptor.forward``;
* ``descriptor (masks)``: ``SilhouetteDescriptor.from_masks`` (outline + descriptor).
"""
from __future__ import annotations

import argparse
import time

import torch

from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.descriptors.contour import outline_points_batch
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.descriptors.descriptor import fit_descriptor
from torchsil.render.silhouettes import render_silhouettes, standing_centre


def rendered_masks(count: int, size: int) -> torch.Tensor:
    """``count`` walk silhouettes [count, size, size] (bool): consecutive frames, 8 azimuths in turn."""
    motion = load_deepmimic("humanoid3d_walk", repeat=max(1, count // 30 + 1))
    body = body_model(motion.skeleton)
    pts = body_points(motion)[:count]
    az = (torch.arange(pts.shape[0]) % 8).to(pts.dtype) * 45.0
    return render_silhouettes(pts, body, az, camera=Camera(image_size=(size, size)), up=motion.skeleton.up,
                              height=body.stature, target=standing_centre(pts, body, motion.skeleton.up))


def best_time(fn, repeats: int, sync) -> float:
    fn()  # warm up (allocator, kernels)
    sync()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64, help="silhouettes per timed call")
    ap.add_argument("--n-points", type=int, default=400)
    ap.add_argument("--size", type=int, default=128, help="mask height = width")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    device = torch.device(args.device)
    sync = (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (lambda: None)

    masks = rendered_masks(args.batch, args.size)
    points, valid, empty = outline_points_batch(masks, args.n_points)
    desc, info = fit_descriptor(points, valid, k=100, seed=0, progress=False)
    desc = desc.to(device).eval()
    points, valid = points.to(device), valid.to(device)
    masks_dev = masks.to(device)
    print(f"{args.batch} masks {args.size}x{args.size}, N = {args.n_points}, K = {desc.k}, device {device}, "
          f"torch {torch.__version__}; codebook fitted in {info['seconds_kmeans']:.1f} s "
          f"({int(empty.sum())} empty masks)")

    sc = desc.shape_context(points, valid)
    stages = {
        "outline": lambda: outline_points_batch(masks_dev, args.n_points),
        "shape context": lambda: desc.shape_context(points, valid),
        "soft histogram": lambda: desc.soft_histogram(sc, valid),
        "descriptor (points)": lambda: desc(points, valid),
        "descriptor (masks)": lambda: desc.from_masks(masks_dev),
    }
    rows = {}
    with torch.inference_mode():
        for threads in args.threads:
            torch.set_num_threads(threads)
            for name, fn in stages.items():
                rows.setdefault(name, {})[threads] = args.batch / best_time(fn, args.repeats, sync)
    head = "| stage | " + " | ".join(f"{t} thread{'s' if t > 1 else ''} (sil/s)" for t in args.threads) + " |"
    print(head)
    print("|" + "---|" * (len(args.threads) + 1))
    for name, by_threads in rows.items():
        print(f"| {name} | " + " | ".join(f"{by_threads[t]:,.0f}" for t in args.threads) + " |")


if __name__ == "__main__":
    main()
