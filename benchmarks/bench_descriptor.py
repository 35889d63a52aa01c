"""Silhouette descriptor throughput: silhouettes per second from masks and from outline points, torch eager.

    python benchmarks/bench_descriptor.py                  # 128x128 masks, N = 400, 1 and 2 threads
    python benchmarks/bench_descriptor.py --threads 1 2 4 --batch 128 --repeats 5
    python benchmarks/bench_descriptor.py --device cuda    # the same stages on a GPU
    python benchmarks/bench_descriptor.py --quick          # smoke run: 8 masks, 1 thread, 1 repeat

Masks are DeepMimic walk frames rendered by :mod:`torchsil.render.silhouettes` at 8 azimuths; the codebook (K = 100) is
fitted on them first. Each stage is timed ``--repeats`` times on one batch, the stages interleaved
(:func:`harness.measure`), and the median is reported as silhouettes per second; the baseline of the ratios is the
naive dense shape context at the same thread count (for the two other shape-context rows). Stages:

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

import math

import harness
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


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=5, threads=(1, 2), quick="8 masks, one thread, one repeat")
    ap.add_argument("--batch", type=int, default=64, help="silhouettes per timed call")
    ap.add_argument("--n-points", type=int, default=400)
    ap.add_argument("--size", type=int, default=128, help="mask height = width")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    if args.quick:
        args.batch, args.threads, args.repeats = 8, [1], 1
    device = torch.device(args.device)
    sync = (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else None
    report = harness.Report("bench_descriptor", args)

    masks = rendered_masks(args.batch, args.size)
    points, valid, empty = outline_points_batch(masks, args.n_points)
    desc, info = fit_descriptor(points, valid, k=100, seed=0, progress=False)
    desc = desc.to(device).eval()
    points, valid = points.to(device), valid.to(device)
    masks_dev = masks.to(device)
    report.note(f"{args.batch} masks {args.size}x{args.size}, N = {args.n_points}, K = {desc.k}, device {device}; "
                f"codebook fitted in {info['seconds_kmeans']:.1f} s ({int(empty.sum())} empty masks)")

    sc = desc.shape_context(points, valid)
    same = torch.equal(shape_context(points, valid, backend="torch"), sc)
    naive = naive_dense_shape_context(points, valid)
    moved = float(((naive - sc).abs().amax(-1) > 1e-6).float().mean())
    report.note(f"shape-context counting: {kernel_backend() if device.type == 'cpu' else 'torch'}; torch ops give "
                f"the same histograms: {same}; the naive dense baseline differs in {100 * moved:.3f} % of rows "
                f"(pairs within a rounding of an edge)")
    report.data.update(same_histograms=same, naive_rows_differing=moved)
    stages = {
        "outline": lambda: outline_points_batch(masks_dev, args.n_points),
        "shape context": lambda: desc.shape_context(points, valid),
        "shape context (torch ops)": lambda: shape_context(points, valid, backend="torch"),
        "shape context (naive dense)": lambda: naive_dense_shape_context(points, valid),
        "soft histogram": lambda: desc.soft_histogram(sc, valid),
        "descriptor (points)": lambda: desc(points, valid),
        "descriptor (masks)": lambda: desc.from_masks(masks_dev),
    }
    base = "shape context (naive dense)"
    with torch.inference_mode():
        for threads in args.threads:
            harness.set_threads(threads)
            for name, t in harness.measure(stages, repeats=args.repeats, sync=sync).items():
                report.add(name, args.batch / t.median, "silhouettes/s", group=f"{threads} thread(s)",
                           baseline=base if name.startswith("shape context (") and name != base
                           or name == "shape context" else None)
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
