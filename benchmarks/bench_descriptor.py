"""Silhouette descriptor throughput: silhouettes per second from masks and from outline points, torch eager.

Run from the repository root:

    PYTHONPATH=. python benchmarks/bench_descriptor.py                  # 128x128 masks, N = 400, 1 and 2 threads
    PYTHONPATH=. python benchmarks/bench_descriptor.py --threads 1 2 4 --batch 128 --repeats 5
    PYTHONPATH=. python benchmarks/bench_descriptor.py --device cuda    # the same stages on a GPU

Masks are DeepMimic walk frames rendered by :mod:`torchsil.render.silhouettes` at 8 azimuths; the codebook (K = 100) is
fitted on them first. Each stage is timed ``--repeats`` times on one batch, the stages interleaved (one call of
each in turn, so that a load change on the shared machine hits all of them alike), and the median is reported.
Stages:

* ``outline``: masks → outline points (OpenCV contours + arc-length resampling, a Python loop over masks);
* ``shape context``: points → [B, N, 60] histograms (the C counting kernel where it builds, see
  :func:`torchsil.descriptors.shape_context.kernel_backend`);
* ``shape context (torch ops)``: the same with ``backend="torch"`` (the path of GPUs, ONNX export and machines
  without a C compiler);
* ``shape context (naive dense)``: the baseline, :func:`naive_dense_shape_context`: all pairs at once,
  norm, atan2, bucketize, one scatter_add;
* ``soft histogram``: histograms → z [B, 100];
* ``descriptor (points)``: the two together, ``SilhouetteDescriptor.forward``;
* ``descriptor (masks)``: ``SilhouetteDescriptor.from_masks`` (outline + descriptor).
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import torch

from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.descriptors.contour import outline_points_batch
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.descriptors.descriptor import fit_descriptor
from torchsil.descriptors.shape_context import kernel_backend, radial_edges, shape_context
from torchsil.render.silhouettes import render_silhouettes, standing_centre


def rendered_masks(count: int, size: int) -> torch.Tensor:
    """``count`` walk silhouettes [count, size, size] (bool): consecutive frames, 8 azimuths in turn."""
    motion = load_deepmimic("humanoid3d_walk", repeat=max(1, count // 30 + 1))
    body = body_model(motion.skeleton)
    pts = body_points(motion)[:count]
    az = (torch.arange(pts.shape[0]) % 8).to(pts.dtype) * 45.0
    return render_silhouettes(pts, body, az, camera=Camera(image_size=(size, size)), up=motion.skeleton.up,
                              height=body.stature, target=standing_centre(pts, body, motion.skeleton.up))


def naive_dense_shape_context(points: torch.Tensor, valid: torch.Tensor, n_radial: int = 5, n_angular: int = 12,
                              r_inner: float = 0.02, r_outer: float = 0.25) -> torch.Tensor:
    """Baseline: the textbook dense version (pairwise differences, norm, atan2, bucketize, scatter_add), [B, N, 60].

    The same bins as :func:`shape_context` up to pairs within a rounding of an edge (log-radius by bucketize of
    the distance, angle by atan2); written as one would first write it, all ``B·N²`` pairs at once.
    """
    B, N, _ = points.shape
    v = points[..., 1]
    inf = torch.full_like(v, float("inf"))
    h = torch.where(valid, v, -inf).amax(1) - torch.where(valid, v, inf).amin(1)  # [B]
    d = points[:, None, :, :] - points[:, :, None, :]  # [B, i, j, 2]  j − i
    dist = d.norm(dim=-1) / h[:, None, None].clamp_min(1e-12)  # [B, N, N] in heights
    edges = torch.tensor(radial_edges(n_radial, r_inner, r_outer), dtype=points.dtype, device=points.device)
    r = torch.bucketize(dist, edges, right=True)  # [B, N, N] 0..R (R: outside)
    ang = torch.atan2(-d[..., 1], d[..., 0])  # image-up as up
    w = 2 * math.pi / n_angular
    a = torch.floor(torch.remainder(ang + w / 4, 2 * math.pi) / w).long().clamp_max(n_angular - 1)
    ok = valid[:, :, None] & valid[:, None, :] & ~torch.eye(N, dtype=torch.bool, device=points.device)
    ok &= (h > 0)[:, None, None] & (r < n_radial)
    idx = torch.where(ok, r * n_angular + a, n_radial * n_angular)  # [B, N, N], last bin: discarded
    hist = torch.zeros(B, N, n_radial * n_angular + 1, dtype=points.dtype, device=points.device)
    hist.scatter_add_(2, idx, torch.ones_like(idx, dtype=points.dtype))
    hist = hist[..., :-1]
    return hist * (valid.to(points.dtype) / hist.sum(-1).clamp_min(1.0))[..., None]


def median_times(stages: dict, repeats: int, sync) -> dict:
    """Seconds per call of each stage: median of ``repeats`` calls, the stages interleaved."""
    for fn in stages.values():  # warm up (allocator, kernels, the C kernel's first build)
        fn()
    sync()
    times = {name: [] for name in stages}
    for _ in range(repeats):
        for name, fn in stages.items():
            t0 = time.perf_counter()
            fn()
            sync()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64, help="silhouettes per timed call")
    ap.add_argument("--n-points", type=int, default=400)
    ap.add_argument("--size", type=int, default=128, help="mask height = width")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=5)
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
    same = torch.equal(shape_context(points, valid, backend="torch"), sc)
    naive = naive_dense_shape_context(points, valid)
    moved = float(((naive - sc).abs().amax(-1) > 1e-6).float().mean())
    print(f"shape-context counting: {kernel_backend() if device.type == 'cpu' else 'torch'}; torch ops give the "
          f"same histograms: {same}; the naive dense baseline differs in {100 * moved:.3f} % of rows (pairs "
          f"within a rounding of an edge)")
    stages = {
        "outline": lambda: outline_points_batch(masks_dev, args.n_points),
        "shape context": lambda: desc.shape_context(points, valid),
        "shape context (torch ops)": lambda: shape_context(points, valid, backend="torch"),
        "shape context (naive dense)": lambda: naive_dense_shape_context(points, valid),
        "soft histogram": lambda: desc.soft_histogram(sc, valid),
        "descriptor (points)": lambda: desc(points, valid),
        "descriptor (masks)": lambda: desc.from_masks(masks_dev),
    }
    rows = {}
    with torch.inference_mode():
        for threads in args.threads:
            torch.set_num_threads(threads)
            for name, t in median_times(stages, args.repeats, sync).items():
                rows.setdefault(name, {})[threads] = args.batch / t
    head = "| stage | " + " | ".join(f"{t} thread{'s' if t > 1 else ''} (sil/s)" for t in args.threads) + " |"
    print(head)
    print("|" + "---|" * (len(args.threads) + 1))
    for name, by_threads in rows.items():
        print(f"| {name} | " + " | ".join(f"{by_threads[t]:,.0f}" for t in args.threads) + " |")
    base = rows["shape context (naive dense)"]
    for name in ("shape context", "shape context (torch ops)"):
        print(f"{name} / naive dense: " + ", ".join(f"{rows[name][t] / base[t]:.1f}x ({t} thread{'s' if t > 1 else ''})"
                                                   for t in args.threads))


if __name__ == "__main__":
    main()
