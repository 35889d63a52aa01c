"""Reprojection IoU: the reference on the tracker's own rendered test sequence, and the real clip per segmenter.

1. **Reference**: the model's test sequence (``train_config['test']``, default ``walker/turn_left1:x7``) rendered as
   training renders it (:func:`torchsil.render.dataset.build_silhouette_set`, camera at ``val_azimuth_deg``), tracked
   from the true first two poses as the training evaluation does and with ``init="auto"``, scored by
   :func:`torchsil.tracking.quality.reference_reprojection_iou` (the render as rendered) and, as ``torchsil track``
   scores video, after reframing both with the training framing (``tracker.framing``, else
   :func:`torchsil.render.framing.training_framing`). The baseline of its ratios: the true poses' IoU.
2. **Real clip**: ``torchsil track`` on the green-screen clip with each segmenter (learned, median, mog2), timed end
   to end (wall clock, a fresh process each) with the per-stage times the command prints; its IoU summary (the
   ``.npz``'s per-frame ``reprojection_iou``: median, the baseline of the ratios being the learned segmenter's);
   one overlay frame per backend saved as ``docs/video_quality_<backend>.png`` (``--docs``).
3. **145 frames** (``--long``): the issue's end-to-end target, ``torchsil track`` with the default (learned)
   segmenter on a 145-frame 640 × 360 clip: the green-screen clip downscaled and played forward then backward
   (83 + 62 frames, so the walk stays continuous), written as MJPG; wall clock and the process's CPU time.

About 4 minutes on the shared 2-core machine:

    python benchmarks/reprojection_quality.py --model runs/default/model.pt
    python benchmarks/reprojection_quality.py --model runs/default/model.pt --skip-reference --long
    python benchmarks/reprojection_quality.py --model runs/default/model.pt --quick  # smoke run: 12 frames, learned
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import harness
import numpy as np
import torch

from torchsil.mocap.sources import align_to_skeleton, load_motion
from torchsil.render.camera import Camera
from torchsil.render.dataset import SequenceSpec, build_silhouette_set
from torchsil.render.framing import training_framing
from torchsil.runtime.quality import format_iou_summary, iou_summary
from torchsil.runtime.video import read_video
from torchsil.tracking.model_io import load_model, read_model_file
from torchsil.tracking.quality import reference_reprojection_iou, reprojection_iou

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO.parent / "shared" / "data" / "video" / "cg_greenscreen_character_walking_short.avi"
BACKENDS = ("learned", "median", "mog2")
ENV = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


def reference(report: harness.Report, model: Path, frames: int | None) -> None:
    payload = read_model_file(model)
    tracker = load_model(model)
    cfg = payload["train_config"]
    camera = Camera(image_size=(cfg["image_size"], cfg["image_size"]))
    motion = align_to_skeleton(load_motion(cfg["test"], fps=cfg["fps"]), tracker.codec.skeleton)
    test = build_silhouette_set([SequenceSpec(motion, cfg["val_azimuth_deg"])], tracker.codec, camera=camera,
                                n_points=cfg["n_points"], progress=False)
    masks, x_all = test.masks[:frames], test.x[:frames]
    x_true = x_all.to(torch.float32)
    group = f"reference: {cfg['test']} ({len(masks)} frames, {cfg['image_size']} px), median reprojection IoU"
    truth = reference_reprojection_iou(tracker, x_all, masks, camera=camera)
    print(f"  true poses          : {format_iou_summary(truth)}")
    base = "true poses"
    report.add(base, truth["median"], "IoU", group=group, p10=truth["p10"])
    framing = getattr(tracker, "framing", None) or training_framing(tracker.codec, camera)
    norm = framing.normalise(masks.numpy(), None)
    for label, init in (("init = true x[:2]", x_true[:2]), ("init = auto", "auto")):
        res, seconds = harness.timed(tracker.track, masks, init)
        ref = reference_reprojection_iou(tracker, res.x.double(), masks, camera=camera)
        video_like = iou_summary(reprojection_iou(tracker, res.x.double(), norm, camera=camera,
                                                  framing=framing).numpy())
        print(f"  {label:20s}: {format_iou_summary(ref)}  | reframed as video: {format_iou_summary(video_like)}"
              f"  ({seconds:.1f} s)")
        report.add(f"tracked, {label}", ref["median"], "IoU", group=group, baseline=base,
                   p10=ref["p10"], reframed_as_video=video_like["median"], track_s=seconds)


def real_clip(report: harness.Report, model: Path, out_dir: Path, max_height: int, docs: bool,
              backends: tuple[str, ...], max_frames: int | None) -> None:
    group = f"the green-screen clip through `torchsil track`, median reprojection IoU (max height {max_height})"
    for backend in backends:
        out = out_dir / f"{backend}.bvh"
        overlay = out_dir / f"{backend}.mp4"
        cmd = [sys.executable, "-m", "torchsil", "track", "--model", str(model), "--video", str(CLIP),
               "--out", str(out), "--overlay", str(overlay), "--segmenter", backend, "--max-height", str(max_height)]
        cmd += [] if max_frames is None else ["--max-frames", str(max_frames)]
        res, wall = harness.timed(subprocess.run, cmd, env=ENV, capture_output=True, text=True)
        lines = [ln for ln in res.stderr.splitlines() if "reprojection IoU" in ln or "warning" in ln
                 or "error" in ln or "frames at" in ln]
        print(f"{backend:8s} rc {res.returncode}, end to end {wall:.1f} s")
        for ln in lines:
            print(f"   {ln}")
        if res.returncode:
            report.note(f"{backend}: torchsil track failed (exit status {res.returncode}): {res.stderr[-500:]}")
            continue
        data = np.load(out.with_suffix(".npz"))
        ious = np.asarray(data["reprojection_iou"], dtype=float) if "reprojection_iou" in data else np.array([np.nan])
        ok = ious[np.isfinite(ious)]
        report.add(backend, float(np.median(ok)) if ok.size else float("nan"), "IoU", group=group,
                   baseline=None if backend == backends[0] else backends[0], end_to_end_s=wall,
                   frames_found=int(np.asarray(data["found"]).sum()))
        if not docs:
            continue
        cap = cv2.VideoCapture(str(overlay))
        t_show = int(np.flatnonzero(data["found"])[len(np.flatnonzero(data["found"])) // 2])
        frame = None
        for _ in range(t_show + 1):
            ok, frame = cap.read()
        cap.release()
        path = REPO / "docs" / f"video_quality_{backend}.png"
        cv2.imwrite(str(path), frame)
        print(f"   frame {t_show} → {path.relative_to(REPO)}")


def long_clip(path: Path, frames: int = 145) -> None:
    """The green-screen clip at 640 × 360, forward then backward (a continuous walk), ``frames`` long, MJPG."""
    full, fps = read_video(CLIP)
    small = [cv2.resize(f, (640, 360), interpolation=cv2.INTER_AREA) for f in full]
    seq = (small + small[-2::-1]) * (1 + frames // (2 * len(small)))
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (640, 360))
    for f in seq[:frames]:
        wr.write(f)
    wr.release()


def time_long(report: harness.Report, model: Path, out_dir: Path) -> None:
    clip = out_dir / "walk145.avi"
    long_clip(clip)
    c0 = os.times()
    res, wall = harness.timed(subprocess.run, [sys.executable, "-m", "torchsil", "track", "--model", str(model),
                                               "--video", str(clip), "--out", str(out_dir / "walk145.bvh")],
                              env=ENV, capture_output=True, text=True)
    c1 = os.times()
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    lines = [ln for ln in res.stderr.splitlines() if "times:" in ln or "warning" in ln or "error" in ln]
    print(f"145 frames, 640 x 360, learned: rc {res.returncode}, end to end {wall:.1f} s wall, {cpu:.1f} s CPU "
          f"(load average {' '.join(f'{x:.1f}' for x in os.getloadavg())})")
    for ln in lines:
        print(f"   {ln}")
    report.add("145 frames, 640 x 360, learned: end to end", wall, "s wall", group="`torchsil track`, 145 frames",
               cpu_s=cpu, exit_status=res.returncode)


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=1, quick="the first 12 frames, the learned segmenter only, no --long")
    ap.add_argument("--model", type=Path, required=True, help="a trained model.pt")
    ap.add_argument("--max-height", type=int, default=360, help="the clip is downscaled to this height (640x360)")
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--skip-clip", action="store_true")
    ap.add_argument("--docs", action="store_true", help="save one overlay frame per backend into docs/")
    ap.add_argument("--long", action="store_true", help="time track on a 145-frame 640x360 clip (learned)")
    args = ap.parse_args(argv)
    frames, backends = (12, BACKENDS[:1]) if args.quick else (None, BACKENDS)
    args.long = args.long and not args.quick
    harness.set_threads(args.threads[0])
    report = harness.Report("reprojection_quality", args)
    if not args.skip_reference:
        reference(report, args.model, frames)
    if not args.skip_clip:
        if not CLIP.is_file():
            raise SystemExit(f"the clip {CLIP} is not here")
        with tempfile.TemporaryDirectory() as tmp:
            real_clip(report, args.model, Path(tmp), args.max_height, args.docs, backends, frames)
            if args.long:
                time_long(report, args.model, Path(tmp))
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
