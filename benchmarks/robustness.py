"""How far the descriptor z moves under segmentation errors, compared with how far it moves between poses.

About 6 minutes on a shared 2-core machine (most of it the 3 744 corrupted silhouettes' shape contexts and the
20-setting study):

    python benchmarks/robustness.py                          # prints the tables
    python benchmarks/robustness.py --doc docs/robustness.md # also rewrites the page of figures
    python benchmarks/robustness.py --max-samples 20000 --json /tmp/robustness.json
    python benchmarks/robustness.py --quick                  # smoke run: 6 frames, fewer views, 2 settings

Data: the DeepMimic walk (``humanoid3d_walk``, 39 frames at 30 fps, one gait cycle) rendered by
:mod:`torchsil.render.silhouettes` at 128 × 128. The codebook (K = 100) is fitted on the 39 frames at 12 azimuths
(0°, 30°, …); the measurements use the 39 frames at 8 other azimuths (15°, 60°, 105°, …, 330°).

Measure: the relative distance ``‖z' − z‖ / ‖z‖`` (median and 90th percentile over the 312 test silhouettes)
for each corruption of :func:`torchsil.render.corrupt.corrupt_silhouettes` at strengths 0.1 / 0.3 / 0.5 (the changed
area as a fraction of the body's), against the same distance between neighbouring frames (1 frame apart at
30 fps, same view), 5 frames apart, 10° of camera azimuth, and against resampling the outline (N = 400 vs
399 points: the floor below which differences are sampling noise). The baseline of the ratios: the 1-frame step.

Study: σ (as a multiple of the median nearest-centre distance) and the number of centres each point votes
into, scored by (a) the corruption-to-pose ratio — the median distance under the four corruptions at
strength 0.3, divided by the median distance between frames 5 apart (lower: corruptions look less like a pose
change) — and (b) nearest-neighbour pose retrieval: for each corrupted (strength 0.3) test silhouette, is the
training silhouette with the nearest z within ±2 frames (cyclic) and ±30° of azimuth? The baseline of its ratios:
the default setting.
"""
from __future__ import annotations

import time
from pathlib import Path

import harness
import torch

from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.descriptors.contour import outline_points_batch
from torchsil.render.corrupt import corrupt_silhouettes
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.descriptors.descriptor import fit_descriptor
from torchsil.render.silhouettes import render_silhouettes, standing_centre
from torchsil.descriptors.shape_context import shape_context
from torchsil.descriptors.soft_histogram import DEFAULT_N_NEIGHBOURS, DEFAULT_SIGMA_SCALE, soft_histogram

MODES = ("holes", "shadow", "ragged", "bar")
STRENGTHS = (0.1, 0.3, 0.5)
TRAIN_AZ = tuple(30.0 * k for k in range(12))
TEST_AZ = tuple(15.0 + 45.0 * k for k in range(8))
SIGMA_SCALES = (0.25, 0.5, 1.0, 2.0)
NEIGHBOURS = (1, 3, 5, 10, 20)


class Walk:
    """The rendered walk: ``masks(frames, azimuths)`` → [len, 128, 128] for paired frame and azimuth lists."""

    def __init__(self, size: int) -> None:
        motion = load_deepmimic("humanoid3d_walk")
        self.up = motion.skeleton.up
        self.body = body_model(motion.skeleton)
        self.points = body_points(motion)  # [T, P, 3]
        self.frames = self.points.shape[0]
        self.camera = Camera(image_size=(size, size))

    def masks(self, frames: torch.Tensor, azimuths: torch.Tensor) -> torch.Tensor:
        pts = self.points[frames % self.frames]
        return render_silhouettes(pts, self.body, azimuths.to(pts.dtype), camera=self.camera, up=self.up,
                                  height=self.body.stature, target=standing_centre(pts, self.body, self.up))


def grid(frames: int, azimuths) -> tuple[torch.Tensor, torch.Tensor]:
    """All (frame, azimuth) pairs, frame-major."""
    f = torch.arange(frames).repeat_interleave(len(azimuths))
    a = torch.tensor(azimuths, dtype=torch.float64).repeat(frames)
    return f, a


def contexts(masks: torch.Tensor, n_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    points, valid, _ = outline_points_batch(masks, n_points)
    return shape_context(points, valid), valid


def rel(z1: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
    return (z1 - z0).norm(dim=1) / z0.norm(dim=1).clamp(min=1e-12)


def quantiles(x: torch.Tensor) -> tuple[float, float]:
    return float(x.median()), float(x.quantile(0.9))


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=1, quick="6 frames, 4 training and 2 test views, 5,000 k-means samples, "
                        "2 (σ, neighbours) settings")
    ap.add_argument("--doc", type=Path, help="also write the page of figures here (docs/robustness.md)")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--n-points", type=int, default=400)
    ap.add_argument("--max-samples", type=int, default=50_000, help="shape contexts used by k-means")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    harness.set_threads(args.threads[0])
    report = harness.Report("robustness", args)
    walk = Walk(args.size)
    T = walk.frames  # the gait cycle (frame differences wrap at T)
    frames, train_az, test_az = T, TRAIN_AZ, TEST_AZ
    sigma_scales, neighbours = SIGMA_SCALES, NEIGHBOURS
    if args.quick:
        frames, train_az, test_az, args.max_samples = 6, TRAIN_AZ[::3], TEST_AZ[:2], 5_000
        sigma_scales, neighbours = (DEFAULT_SIGMA_SCALE,), (DEFAULT_N_NEIGHBOURS, 10)

    tr_f, tr_a = grid(frames, train_az)
    train_masks = walk.masks(tr_f, tr_a)
    train_points, train_valid, _ = outline_points_batch(train_masks, args.n_points)
    desc, info = fit_descriptor(train_points, train_valid, k=100, seed=args.seed, max_samples=args.max_samples,
                                progress=True)
    median_nn = info["median_nn_distance"]
    print(f"codebook: {info['n_samples']} of {info['n_shape_contexts']} shape contexts, {info['n_iter']} iterations, "
          f"{info['seconds_kmeans']:.1f} s; median nearest-centre distance {median_nn:.4f}")
    centres = desc.soft_histogram.centres

    te_f, te_a = grid(frames, test_az)
    clean = walk.masks(te_f, te_a)
    sets = {"clean": contexts(clean, args.n_points),
            "next frame": contexts(walk.masks(te_f + 1, te_a), args.n_points),
            "5 frames": contexts(walk.masks(te_f + 5, te_a), args.n_points),
            "azimuth +10°": contexts(walk.masks(te_f, te_a + 10.0), args.n_points),
            "outline N - 1": contexts(clean, args.n_points - 1),
            "train": contexts(train_masks, args.n_points)}
    for mode in MODES:
        for s in STRENGTHS:
            sets[f"{mode} {s:g}"] = contexts(corrupt_silhouettes(clean, mode, s, seed=args.seed), args.n_points)
    print(f"shape contexts of {sum(v[0].shape[0] for v in sets.values())} silhouettes", flush=True)

    def z_of(name: str, sigma_scale: float, n: int) -> torch.Tensor:
        sc, valid = sets[name]
        return soft_histogram(sc, centres, valid, sigma=sigma_scale * median_nn, n_neighbours=n)

    # main table at the defaults
    zs = {name: z_of(name, DEFAULT_SIGMA_SCALE, DEFAULT_N_NEIGHBOURS) for name in sets}
    step = quantiles(rel(zs["next frame"], zs["clean"]))[0]
    lines = ["| perturbation | median ‖z′ − z‖/‖z‖ | 90th percentile | median / 1-frame step |", "|---|---|---|---|"]
    reference = ["next frame", "5 frames", "azimuth +10°", "outline N - 1"]
    names = reference + [f"{m} {s:g}" for m in MODES for s in STRENGTHS]
    group = f"relative distance ‖z′ − z‖/‖z‖, median over {len(te_f)} silhouettes (ratio: / the 1-frame step)"
    for name in names:
        med, p90 = quantiles(rel(zs[name], zs["clean"]))
        label = {"next frame": "next frame (1/30 s)", "5 frames": "5 frames (1/6 s)",
                 "outline N - 1": "outline resampled (N = 399)"}.get(name, name)
        lines.append(f"| {label} | {med:.3f} | {p90:.3f} | {med / step:.2f} |")
        report.add(label, med, "relative", group=group, p90=p90,
                   baseline=None if name == "next frame" else "next frame (1/30 s)")
    main_table = "\n".join(lines)

    # sigma / neighbours study
    train_frame, train_az = tr_f, tr_a
    study = ["| σ / median NN distance | neighbours | corruption / 5-frame ratio | NN retrieval, clean "
             "| NN retrieval, corrupted 0.3 |", "|---|---|---|---|---|"]

    def retrieval(z: torch.Tensor, zt: torch.Tensor) -> torch.Tensor:
        nn = torch.cdist(z, zt).argmin(dim=1)  # [test] nearest training silhouette
        df = (train_frame[nn] - te_f).remainder(T)
        df = torch.minimum(df, T - df)
        da = (train_az[nn] - te_a).remainder(360.0)
        da = torch.minimum(da, 360.0 - da)
        return ((df <= 2) & (da <= 30.0)).double().mean()

    group = "σ and neighbours (ratio: corruption / 5-frame distance, against the default setting's)"
    default = f"σ {DEFAULT_SIGMA_SCALE:g} × median NN, {DEFAULT_N_NEIGHBOURS} neighbours (default)"
    for sigma_scale in sigma_scales:
        for n in neighbours:
            z0, z5 = z_of("clean", sigma_scale, n), z_of("5 frames", sigma_scale, n)
            zt = z_of("train", sigma_scale, n)
            far = float(rel(z5, z0).median())
            corr = [z_of(f"{m} 0.3", sigma_scale, n) for m in MODES]
            ratio = sum(float(rel(zc, z0).median()) for zc in corr) / len(MODES) / far
            acc = float(torch.stack([retrieval(zc, zt) for zc in corr]).mean())
            acc_clean = float(retrieval(z0, zt))
            mark = " (default)" if (sigma_scale, n) == (DEFAULT_SIGMA_SCALE, DEFAULT_N_NEIGHBOURS) else ""
            study.append(f"| {sigma_scale:g}{mark} | {n} | {ratio:.3f} | {acc_clean:.1%} | {acc:.1%} |")
            name = default if mark else f"σ {sigma_scale:g} × median NN, {n} neighbours"
            report.add(name, ratio, "corruption / 5 frames", group=group, baseline=None if mark else default,
                       nn_retrieval_clean=acc_clean, nn_retrieval_corrupted=acc)
    study_table = "\n".join(study)

    if args.doc is None:
        return report.finish()
    seconds = time.perf_counter() - report.started
    doc = f"""# Descriptor robustness

Generated by `python benchmarks/robustness.py --doc docs/robustness.md` ({seconds:.0f} s). Descriptor:
N = {args.n_points} outline points, 5 × 12 shape contexts (radii 0.02-0.25 of the silhouette height), K = 100
centres fitted on the DeepMimic walk (39 frames × 12 azimuths, {info['n_samples']} shape contexts),
σ = {DEFAULT_SIGMA_SCALE:g} × the median nearest-centre distance ({median_nn:.4f}), {DEFAULT_N_NEIGHBOURS}
neighbours. Test: the same 39 frames at 8 other azimuths (312 silhouettes, 128 × 128); corruption strength =
changed area / body area (`torchsil.render.corrupt.corrupt_silhouettes`, seed {args.seed}).

Relative distance ‖z′ − z‖ / ‖z‖ from the clean silhouette's z, with pose and view changes for scale:

{main_table}

Reading it: the last column says how many 1-frame pose steps a corruption is worth. The descriptor is local
(each shape context is normalised by its own region), so a corruption disturbs z roughly in proportion to the
outline it changes; a corruption larger than a frame step is one the regressor must learn to discount (the
tracker's dynamics carry it through a few such frames).

## Choice of σ and the number of neighbours

Scores on the same data (corruptions at strength 0.3). Ratio: mean over the four modes of the median
corruption distance, divided by the median distance between frames 5 apart (lower is better). NN retrieval:
fraction of corrupted test silhouettes whose nearest training z (Euclidean, as the paper compares histograms)
is within ±2 frames and ±30° of azimuth (higher is better; front/back and left/right leg ambiguities cap it).

{study_table}
"""
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text(doc)
    print(f"wrote {args.doc}")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
