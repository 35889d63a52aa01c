"""Person segmentation: frames per second of each backend at 640 × 360, and IoU against chroma-key truth.

    OMP_NUM_THREADS=1 python benchmarks/bench_segment.py                    # 1 and 2 ONNX Runtime threads
    OMP_NUM_THREADS=1 python benchmarks/bench_segment.py --frames 40 --threads 1

Speed: the green-screen clip (../shared/data/video/cg_greenscreen_character_walking_short.avi, downscaled to
640 × 360; a synthetic scene when it is absent), each backend over ``--frames`` frames, best of ``--repeats``
runs, wall clock. ``learned`` is also split into its stages (selfie segmenter on the whole frame, pose-model crop
and inference, the rest: resizes, warps, components). ``median`` / ``mog2`` process the clip as a whole (their
figure includes the background estimate / MOG2 learning pass). Ratios are against ``median`` in the same run.

IoU (every frame of the clip): against the chroma-key truth (tests/segment/segment_helpers.py), on the clip as
filmed (static camera, green screen) and composited over a background panning 9 px per frame (moving camera).
The load average is printed: on a shared machine the absolute numbers move with it, the ratios less.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests" / "segment")]

from segment_helpers import iou, load_clip, panning_composite, textured_panorama  # noqa: E402
from torchsil.runtime import segment as S  # noqa: E402

SHARED = REPO.parent / "shared" / "data"


def best_time(fn, repeats: int) -> tuple[float, float]:
    """(best wall seconds, best process CPU seconds) of ``repeats`` calls."""
    best, best_cpu = float("inf"), float("inf")
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return best, best_cpu


def stage_times(seg: S.LearnedSegmenter, frames: np.ndarray) -> dict[str, float]:
    """Mean ms per frame of the learned backend's stages (model calls timed inside the stage functions)."""
    sel, pose = seg._selfie, seg._pose
    acc = {"selfie": 0.0, "pose": 0.0}

    class Timed:
        def __init__(self, sess, key):
            self.sess, self.key = sess, key

        def run(self, *a, **k):
            t0 = time.perf_counter()
            out = self.sess.run(*a, **k)
            acc[self.key] += time.perf_counter() - t0
            return out

        def get_inputs(self):
            return self.sess.get_inputs()

    seg._selfie, seg._pose = Timed(sel, "selfie"), Timed(pose, "pose")
    try:
        t0 = time.perf_counter()
        seg.segment(frames)
        total = time.perf_counter() - t0
    finally:
        seg._selfie, seg._pose = sel, pose
    n = len(frames)
    return {"selfie model": 1e3 * acc["selfie"] / n, "pose model": 1e3 * acc["pose"] / n,
            "rest": 1e3 * (total - acc["selfie"] - acc["pose"]) / n, "total": 1e3 * total / n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=30, help="frames timed per backend")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="ONNX Runtime intra-op threads")
    ap.add_argument("--no-iou", action="store_true", help="speed only")
    args = ap.parse_args()
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
    if SHARED.is_dir():
        frames, alpha, truth = load_clip(SHARED)
        source = "green-screen clip"
    else:
        frames, alpha, truth = np.stack([textured_panorama(360, 640, t) for t in range(args.frames)]), None, None
        source = "synthetic scenes (shared data absent)"
    clip = frames[:args.frames]
    print(f"speed on {len(clip)} frames of the {source}, 640 x 360, best of {args.repeats}")
    fps: dict[str, tuple[float, float]] = {}
    for name in ("median", "mog2"):
        seg = S.make_segmenter(name)
        wall, cpu = best_time(lambda: seg.segment(clip), args.repeats)
        fps[name] = (len(clip) / wall, len(clip) / cpu)
    for th in args.threads:
        seg = S.make_segmenter("learned", threads=th)
        seg.segment(clip[:2])  # warm-up
        wall, cpu = best_time(lambda: seg.segment(clip), args.repeats)
        fps[f"learned, {th} thread{'s' * (th > 1)}"] = (len(clip) / wall, len(clip) / cpu)
        st = stage_times(seg, clip)
        print(f"  learned ({th} thr) wall ms/frame: " + ", ".join(f"{k} {v:.1f}" for k, v in st.items()))
    print("  (frames per CPU-second = frames/s on one quiet core for 1 thread; with 2 threads it sums both)")
    for k, (v, c) in fps.items():
        print(f"  {k:<20s} {v:7.1f} frames/s wall  x{v / fps['median'][0]:.2f} vs median   "
              f"{c:7.1f} frames per CPU-second")
    if args.no_iou or truth is None:
        return 0
    print(f"IoU against the chroma-key truth, all {len(frames)} frames")
    learned = S.make_segmenter("learned")
    moving = panning_composite(frames, alpha, pan_px=9)
    for label, video in (("static green screen", frames), ("panning background", moving)):
        for name in ("learned", "learned t=0.8", "median", "mog2"):
            seg = S.LearnedSegmenter(threshold=0.8) if name == "learned t=0.8" else (
                learned if name == "learned" else S.make_segmenter(name))
            s = iou(seg.segment(video), truth)
            print(f"  {label:<20s} {name:<14s} IoU median {np.median(s):.3f}  min {s.min():.3f}  "
                  f"mean {s.mean():.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
