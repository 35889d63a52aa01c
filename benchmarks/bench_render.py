"""Silhouette rendering throughput: masks per second for DeepMimic walk poses at 8 azimuths.

Three bodies in the same run, with their speed as a ratio of the plain body's: ``plain`` (``body_model``),
``varied`` (a sampled :class:`~torchsil.render.variation.BodyShape`: same capsules, other radii) and
``clothed`` (a long coat, a skirt, long hair and a backpack at once: the most capsules an outfit adds), and
``varied+augment`` (the varied body's renders through ``augment_silhouettes(REAL_MASKS)``).

Each body is timed ``--repeats`` times, the bodies interleaved (:func:`harness.measure`); the best is reported.

    python benchmarks/bench_render.py                       # 2,000 masks of 128 x 128, one thread
    python benchmarks/bench_render.py --n 20000 --device cuda --dtype float32
    python benchmarks/bench_render.py --quick               # smoke run: 64 masks, one repeat
"""
from __future__ import annotations

import harness
import torch

from torchsil.render.augment import REAL_MASKS, augment_silhouettes
from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.render.silhouettes import render_silhouettes
from torchsil.render.variation import Outfit, sample_body_shape


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=3, quick="64 masks, one repeat")
    ap.add_argument("--n", type=int, default=2000, help="number of masks")
    ap.add_argument("--size", type=int, default=128, help="image height = width")
    ap.add_argument("--chunk", type=int, default=256, help="poses rasterised at once")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.repeats = 64, 1
    harness.set_threads(args.threads[0])
    report = harness.Report("bench_render", args)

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
    sync = torch.cuda.synchronize if torch.device(args.device).type == "cuda" else None

    def run(body, augment: bool) -> torch.Tensor:
        out = render_silhouettes(points, body, azimuth, camera=camera, up=sk.up, height=sk.height(),
                                 chunk=args.chunk)
        return augment_silhouettes(out, REAL_MASKS, seed=0) if augment else out

    rows = {"plain": (bodies["plain"], False), "varied": (bodies["varied"], False),
            "clothed": (bodies["clothed"], False), "varied+augment": (bodies["varied"], True)}
    rows = {name: (body.to(args.device), augment) for name, (body, augment) in rows.items()}
    fns = {name: (lambda body=body, augment=augment: run(body, augment)) for name, (body, augment) in rows.items()}
    times = harness.measure(fns, repeats=args.repeats, sync=sync)
    for name, (body, augment) in rows.items():
        fill = float(run(body, augment).float().mean())
        report.add(name, args.n / times[name].best, "masks/s", baseline=None if name == "plain" else "plain",
                   capsules=body.num_capsules, seconds=times[name].best, mean_fill=fill)
    report.note(f"{args.n} masks of {args.size}x{args.size} ({args.dtype}, {args.device}, chunk {args.chunk}), "
                f"best of {args.repeats}")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
