"""Reprojection IoU: the reference on the tracker's own rendered test sequence, and the real clip per segmenter.

1. **Reference**: the model's test sequence (``train_config['test']``, default ``walker/turn_left1:x7``) rendered as
   training renders it (:func:`torchsil.render.dataset.build_silhouette_set`, camera at ``val_azimuth_deg``), tracked
   from the true first two poses as the training evaluation does and with ``init="auto"``, scored by
   :func:`torchsil.tracking.quality.reference_reprojection_iou` (the render as rendered) and, as ``torchsil track``
   scores video, after reframing both with the training framing.
2. **Real clip**: ``torchsil track`` on the green-screen clip with each segmenter (learned, median, mog2), timed end
   to end (wall clock, a fresh process each) with the per-stage times the command prints; its IoU summary; one
   overlay frame per backend saved as ``docs/video_quality_<backend>.png`` (``--docs``).
3. **145 frames** (``--long``): the issue's end-to-end target, ``torchsil track`` with the default (learned)
   segmenter on a 145-frame 640 × 360 clip: the green-screen clip downscaled and played forward then backward
   (83 + 62 frames, so the walk stays continuous), written as MJPG; wall clock and the process's CPU time.

Run from the repository root (about 4 minutes on the shared 2-core machine):

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=. python benchmarks/reprojection_quality.py
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
CLIP = Path("/work/shared/data/video/cg_greenscreen_character_walking_short.avi")


def reference(model: Path) -> None:
    from torchsil.cli.track import training_framing
    from torchsil.mocap.sources import align_to_skeleton, load_motion
    from torchsil.render.camera import Camera
    from torchsil.render.dataset import SequenceSpec, build_silhouette_set
    from torchsil.runtime import video as V
    from torchsil.runtime.quality import format_iou_summary, iou_summary
    from torchsil.tracking.model_io import load_model, read_model_file
    from torchsil.tracking.quality import reference_reprojection_iou, reprojection_iou

    payload = read_model_file(model)
    tracker = load_model(model)
    cfg = payload["train_config"]
    camera = Camera(image_size=(cfg["image_size"], cfg["image_size"]))
    motion = align_to_skeleton(load_motion(cfg["test"], fps=cfg["fps"]), tracker.codec.skeleton)
    test = build_silhouette_set([SequenceSpec(motion, cfg["val_azimuth_deg"])], tracker.codec, camera=camera,
                                n_points=cfg["n_points"], progress=False)
    x_true = test.x.to(torch.float32)
    print(f"reference: {cfg['test']} ({len(test)} frames, {cfg['image_size']} px) with {model}")
    truth = reference_reprojection_iou(tracker, test.x, test.masks, camera=camera)
    print(f"  true poses          : {format_iou_summary(truth)}")
    framing = training_framing(tracker.codec, camera)
    fr = (framing.fill, framing.centre_u, framing.centre_v)
    norm = V.normalise_silhouettes(test.masks.numpy(), None, camera.image_size[0], framing.fill,
                                   centre=(framing.centre_u, framing.centre_v))
    for label, init in (("init = true x[:2]", x_true[:2]), ("init = auto", "auto")):
        t0 = time.perf_counter()
        res = tracker.track(test.masks, init)
        ref = reference_reprojection_iou(tracker, res.x.double(), test.masks, camera=camera)
        video_like = iou_summary(reprojection_iou(tracker, res.x.double(), norm, camera=camera, framing=fr).numpy())
        print(f"  {label:20s}: {format_iou_summary(ref)}  | reframed as video: {format_iou_summary(video_like)}"
              f"  ({time.perf_counter() - t0:.1f} s)")


def real_clip(model: Path, out_dir: Path, max_height: int, docs: bool) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    for backend in ("learned", "median", "mog2"):
        out = out_dir / f"{backend}.bvh"
        overlay = out_dir / f"{backend}.mp4"
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-m", "torchsil", "track", "--model", str(model), "--video", str(CLIP),
                              "--out", str(out), "--overlay", str(overlay), "--segmenter", backend, "--max-height",
                              str(max_height)], cwd=REPO, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        lines = [ln for ln in res.stderr.splitlines() if "reprojection IoU" in ln or "warning" in ln
                 or "error" in ln or "frames at" in ln]
        print(f"{backend:8s} rc {res.returncode}, end to end {wall:.1f} s")
        for ln in lines:
            print(f"   {ln}")
        if res.returncode or not docs:
            continue
        data = np.load(out.with_suffix(".npz"))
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
    from torchsil.runtime.video import read_video

    full, fps = read_video(CLIP)
    small = [cv2.resize(f, (640, 360), interpolation=cv2.INTER_AREA) for f in full]
    seq = (small + small[-2::-1]) * (1 + frames // (2 * len(small)))
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (640, 360))
    for f in seq[:frames]:
        wr.write(f)
    wr.release()


def time_long(model: Path, out_dir: Path) -> None:
    clip = out_dir / "walk145.avi"
    long_clip(clip)
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    t0 = time.perf_counter()
    c0 = os.times()
    res = subprocess.run([sys.executable, "-m", "torchsil", "track", "--model", str(model), "--video", str(clip),
                          "--out", str(out_dir / "walk145.bvh")], cwd=REPO, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    c1 = os.times()
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    lines = [ln for ln in res.stderr.splitlines() if "times:" in ln or "warning" in ln or "error" in ln]
    print(f"145 frames, 640 x 360, learned: rc {res.returncode}, end to end {wall:.1f} s wall, {cpu:.1f} s CPU "
          f"(load average {' '.join(f'{x:.1f}' for x in os.getloadavg())})")
    for ln in lines:
        print(f"   {ln}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=Path("/work/runs/baseline/model.pt"))
    ap.add_argument("--max-height", type=int, default=360, help="the clip is downscaled to this height (640x360)")
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--skip-clip", action="store_true")
    ap.add_argument("--docs", action="store_true", help="save one overlay frame per backend into docs/")
    ap.add_argument("--long", action="store_true", help="time track on a 145-frame 640x360 clip (learned)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if not args.skip_reference:
        reference(args.model)
    if not args.skip_clip:
        if not CLIP.is_file():
            sys.exit(f"the clip {CLIP} is not here")
        with tempfile.TemporaryDirectory() as tmp:
            real_clip(args.model, Path(tmp), args.max_height, args.docs)
            if args.long:
                time_long(args.model, Path(tmp))


if __name__ == "__main__":
    main()
