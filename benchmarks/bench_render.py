"""Silhouette rendering throughput: masks per second for DeepMimic walk poses at 8 azimuths.

Three bodies in the same run, with their speed as a ratio of the plain body's: ``plain`` (``body_model``),
``varied`` (a sampled :class:`~torchsil.render.variation.BodyShape`: same capsules, other radii) and
``clothed`` (a long coat, a skirt, long hair and a backpack at once: the most capsules an outfit adds), and
``varied+augment`` (the varied body's renders through ``augment_silhouettes(REAL_MASKS)``).

Run from the repository root:

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_render.py            # 2,000 masks of 128 x 128
    PYTHONPATH=. python benchmarks/bench_render.py --n 20000 --device cuda --dtype float32
"""
from __future__ import annotations

import argparse
import time

import torch

from torchsil.render.augment import REAL_MASKS, augment_silhouettes
from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.render.silhouettes import render_silhouettes
from torchsil.render.variation import Outfit, sample_body_shape


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="number of masks")
    ap.add_argument("--size", type=int, default=128, help="image height = width")
    ap.add_argument("--chunk", type=int, default=256, help="poses rasterised at once")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--repeats", type=int, default=3, help="timed runs (the best is reported)")
    args = ap.parse_args()

    dtype = getattr(torch, args.dtype)
    motion = load_deepmimic("humanoid3d_walk", repeat=4)
    sk = motion.skeleton
    shape = sample_body_shape(torch.Generator().manual_seed(1))
    bodies = {"plain": body_model(sk), "varied": body_model(sk, shape=shape),
              "clothed": body_model(sk, shape=shape, outfit=Outfit(legwear="skirt", coat=0.6, hair="long",
                                                                   bag="backpack"))}
    pts = body_points(motion).to(device=args.device, dtype=dtype)  # [T, P, 3]
    idx = torch.arange(args.n) % pts.shape[0]
    points = pts[idx.to(args.device)]
    azimuth = (torch.arange(args.n, device=args.device) % 8).to(dtype) * 45.0
    camera = Camera(image_size=(args.size, args.size))

    def run(body, augment: bool) -> torch.Tensor:
        out = render_silhouettes(points, body, azimuth, camera=camera, up=sk.up, height=sk.height(),
                                 chunk=args.chunk)
        if augment:
            out = augment_silhouettes(out, REAL_MASKS, seed=0)
        if out.is_cuda:
            torch.cuda.synchronize()
        return out

    print(f"{args.n} masks of {args.size}x{args.size} ({args.dtype}, {args.device}, {torch.get_num_threads()} "
          f"threads, chunk {args.chunk}), best of {args.repeats}:")
    base = None
    for name, body, augment in (("plain", bodies["plain"], False), ("varied", bodies["varied"], False),
                                ("clothed", bodies["clothed"], False), ("varied+augment", bodies["varied"], True)):
        body = body.to(args.device)
        run(body, augment)  # warm-up
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            masks = run(body, augment)
            best = min(best, time.perf_counter() - t0)
        rate = args.n / best
        base = base or rate
        print(f"  {name:15s} {body.num_capsules:3d} capsules: {best:.3f} s, {rate:8,.0f} masks/s "
              f"({rate / base:.2f}x plain); mean fill {masks.float().mean():.3f}")


if __name__ == "__main__":
    main()
