"""Person segmentation: frames per second of each backend at 640 × 360, and IoU against chroma-key truth.

    python benchmarks/bench_segment.py                    # 1 and 2 ONNX Runtime threads
    python benchmarks/bench_segment.py --frames 60 --threads 1
    python benchmarks/bench_segment.py --quick            # smoke run: 6 frames, 1 thread, 1 repeat, speed only

Speed: the green-screen clip (../shared/data/video/cg_greenscreen_character_walking_short.avi, downscaled to
640 × 360; a synthetic scene when it is absent), each backend over ``--frames`` frames, best of ``--repeats``
runs (:func:`harness.measure`, the backends interleaved), wall clock and process CPU time. ``learned`` is the
default (following the person by the landmarks' ROI, guided-filter refinement); ``learned, frame by frame`` is the
previous pipeline (stage 1 on every frame, one candidate, no refinement), the baseline of the ratios, timed in the
same run. The default is also split into its stages (selfie model, pose model, the rest: crop and warps, sigmoid,
guided filter, components).
``median`` / ``mog2`` process the clip as a whole (their figure includes the background estimate / MOG2 pass).

IoU (every frame of the clip): against the chroma-key truth (:func:`torchsil.runtime.greenscreen.luma_refined_alpha`,
the tests' truth too: the colour key with the pixels near its edge decided by the full-resolution luma,
``--key luma``; ``--key chroma``: the colour key alone and a plain alpha blend for the composites, the figures
before), on the clip as filmed (static camera, green screen; also against the colour key alone, for reference) and
on composites of the keyed person over moving backgrounds (the person pasted by the compositing equation; the truth
is then exactly the pasted person): panning 9 px per frame; a shaking hand-held camera, JPEG-compressed; the same,
mirrored, over a dark low-contrast background; over a blurred background (depth of field), JPEG quality 60; the
person at half size (a distant walker), shaking background, JPEG 75.
The load average is printed: on a shared machine the absolute numbers move with it, CPU seconds and ratios less.

``--variants``: the pose model alone, CPU ms per call (median and best of interleaved rounds) for ways to speed it
up that were tried: the shipped model; static int8 quantisation (``onnxruntime.quantization``, QDQ, per channel,
calibrated on crops of the shaking composite, not of the green-screen clip); ``session.set_denormal_as_zero``;
graph optimisation ``ORT_ENABLE_EXTENDED`` instead of the default ``ORT_ENABLE_ALL``. With the fraction of crop
pixels whose mask (logit > 0) differs from the shipped model's.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import harness
import numpy as np

from torchsil.runtime import segment as S
from torchsil.runtime.composite import jpeg, panning_composite, shaking_composite, textured_panorama
from torchsil.runtime.greenscreen import KEYS, SIZE, load_keyed_clip
from torchsil.runtime.video import read_video

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
CLIP = "video/cg_greenscreen_character_walking_short.avi"


# the first release's learned pipeline: stage 1 on every frame, one candidate, one threshold, no refinement
PREVIOUS = dict(track=False, refine=False, candidates=1, reframe=False, coarse_low=0.5, zoom=False)


def stage_times(seg: S.LearnedSegmenter, frames: np.ndarray) -> dict[str, float]:
    """Mean wall ms per frame of the learned backend's stages (model calls timed inside the stage functions)."""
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


def pose_variants(frames: np.ndarray, alpha: np.ndarray, rounds: int = 6) -> None:
    """CPU ms per call of the pose model: shipped, int8 QDQ, denormals as zero, ORT_ENABLE_EXTENDED."""
    import tempfile

    import onnxruntime as ort
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    seg = S.LearnedSegmenter(refine=False)
    video = jpeg(shaking_composite(frames, alpha, seed=1))
    crops, roi = [], None
    for t, f in enumerate(video):
        out = seg.segment_frame(f, roi)
        roi = out.next_roi
        if t % 3 == 0 and out.box is not None:
            crop = cv2.warpAffine(f, S.roi_transform(out.box, seg.roi_scale, 256), (256, 256))
            crops.append(S._to_input(crop))
    src = str(S.MODELS_DIR / S.POSE_MODEL)

    def session(path: str, denormal: bool = False, level=ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
                save: str | None = None):
        o = ort.SessionOptions()
        o.intra_op_num_threads, o.inter_op_num_threads, o.log_severity_level = 1, 1, 3
        o.graph_optimization_level = level
        if denormal:
            o.add_session_config_entry("session.set_denormal_as_zero", "1")
        if save:
            o.optimized_model_filepath = save
        return ort.InferenceSession(path, o, providers=["CPUExecutionProvider"])

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(crops)

        def get_next(self):
            x = next(self.it, None)
            return None if x is None else {"input_1": x}

    with tempfile.TemporaryDirectory() as tmp:
        fp32, pre, qdq = (str(Path(tmp) / n) for n in ("fp32.onnx", "pre.onnx", "qdq.onnx"))
        session(src, level=ort.GraphOptimizationLevel.ORT_ENABLE_BASIC, save=fp32)  # casts folded: float32 weights
        quant_pre_process(fp32, pre, skip_symbolic_shape=True)
        quantize_static(pre, qdq, Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
        sessions = {"shipped": session(src), "int8 QDQ": session(qdq), "denormals as zero": session(src, True),
                    "ORT_ENABLE_EXTENDED": session(src, level=ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED)}
        outputs = ["Identity_1", "Identity_2"]
        ref = [sessions["shipped"].run(outputs, {"input_1": x})[1] > 0 for x in crops]
        ms: dict[str, list[float]] = {k: [] for k in sessions}
        for _ in range(rounds):
            for k, sess in sessions.items():
                c0 = time.process_time()
                for x in crops[:10]:
                    sess.run(outputs, {"input_1": x})
                ms[k].append(1e3 * (time.process_time() - c0) / 10)
        print(f"pose model variants, 1 thread, CPU ms per call over {rounds} interleaved rounds of 10 crops "
              f"(load average {load_text()}):")
        for k, sess in sessions.items():
            diff = np.mean([(sess.run(outputs, {"input_1": x})[1] > 0) != r for x, r in zip(crops, ref)])
            print(f"  {k:<22s} median {np.median(ms[k]):5.1f}  best {min(ms[k]):5.1f}  mask pixels differing "
                  f"{100 * diff:.1f} %")


def half_size(frames: np.ndarray, alpha: np.ndarray, unmix: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The keyed person at half size (130 px tall in 360), lower in the frame, over a shaking background, JPEG."""
    T, H, W = alpha.shape
    M = np.float32([[0.5, 0, W / 4], [0, 0.5, H / 4 + 60]])
    small = np.stack([cv2.warpAffine(f, M, (W, H), flags=cv2.INTER_AREA) for f in frames])
    a = np.stack([cv2.warpAffine(x, M, (W, H), flags=cv2.INTER_LINEAR) for x in alpha])
    return jpeg(shaking_composite(small, a, seed=7, unmix=unmix)), a >= 0.5


def load_text() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=2, threads=(1, 2), quick="6 frames, 1 thread, 1 repeat, speed only")
    ap.add_argument("--frames", type=int, default=60, help="frames timed per backend")
    ap.add_argument("--no-iou", action="store_true", help="speed only")
    ap.add_argument("--variants", action="store_true", help="also time pose-model variants (int8, options)")
    ap.add_argument("--key", choices=KEYS, default="luma",
                    help="the truth: luma-refined chroma key (default), or the colour key alone (the figures before)")
    args = ap.parse_args(argv)
    if args.quick:
        args.frames, args.threads, args.repeats, args.no_iou = 6, [1], 1, True
    harness.set_threads(1)
    report = harness.Report("bench_segment", args)
    report.note(f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}; frames per CPU-second = frames/s on one quiet "
                f"core for 1 thread; with 2 threads it sums both")
    if SHARED.is_dir() and (args.variants or not args.no_iou):
        frames, alpha, truth = load_clip(SHARED, key=args.key)
        source = "green-screen clip"
    elif SHARED.is_dir():  # speed only: the frames without their truth
        full, _ = read_video(SHARED / CLIP, args.frames)
        frames = np.stack([cv2.resize(f, SIZE, interpolation=cv2.INTER_AREA) for f in full])
        alpha = truth = None
        source = "green-screen clip"
    else:
        frames, alpha, truth = np.stack([textured_panorama(360, 640, t) for t in range(args.frames)]), None, None
        source = "synthetic scenes (shared data absent)"
    clip = frames[:args.frames]
    segs: dict[str, S.Segmenter] = {"median": S.make_segmenter("median"), "mog2": S.make_segmenter("mog2")}
    for th in args.threads:
        sfx = f"{th} thread{'s' * (th > 1)}"
        segs[f"learned, frame by frame, {sfx}"] = S.LearnedSegmenter(threads=th, **PREVIOUS)
        segs[f"learned, {sfx}"] = S.LearnedSegmenter(threads=th)
    for seg in segs.values():
        seg.segment(clip[:2])  # warm-up
    times = harness.measure({name: (lambda seg=seg: seg.segment(clip)) for name, seg in segs.items()},
                            repeats=args.repeats, warmup=0)
    group = f"speed, {len(clip)} frames of the {source}, 640 x 360 (ratio: CPU frames/s over frame by frame)"
    base = f"learned, frame by frame, {args.threads[0]} thread{'s' * (args.threads[0] > 1)}"
    for name, t in times.items():
        report.add(name, len(clip) / t.cpu_best, "frames per CPU-second", group=group,
                   baseline=None if name == base else base, wall_frames_per_s=len(clip) / t.best)
    for th in args.threads:
        st = stage_times(segs[f"learned, {th} thread{'s' * (th > 1)}"], clip)
        for k, v in st.items():
            report.add(f"learned ({th} thr): {k}", v, "ms/frame (wall)", group="stages of the learned backend",
                       baseline=None if k == "total" else f"learned ({th} thr): total")
    if args.variants and truth is not None:
        pose_variants(frames, alpha)
    if args.no_iou or truth is None:
        return report.finish()
    unmix = args.key == "luma"
    mirrored = (frames[:, :, ::-1].copy(), alpha[:, :, ::-1].copy(), truth[:, :, ::-1].copy())
    clips = {
        f"static green screen, {args.key} key": (frames, truth),
        "panning 9 px/frame": (panning_composite(frames, alpha, pan_px=9, unmix=unmix), truth),
        "shaking, JPEG 75": (jpeg(shaking_composite(frames, alpha, seed=1, unmix=unmix)), truth),
        "mirrored, dark background": (shaking_composite(mirrored[0], mirrored[1], seed=2, dark=True, unmix=unmix),
                                      mirrored[2]),
        "blurred background, JPEG 60": (jpeg(shaking_composite(frames, alpha, seed=3, blur=3.0, unmix=unmix), 60),
                                        truth),
        "half-size person, JPEG 75": half_size(frames, alpha, unmix),
    }
    if args.key == "luma":  # the same frames against the colour key alone (the truth before)
        clips = {"static green screen, chroma key": (frames, load_clip(SHARED, key="chroma")[2]), **clips}
    backends = {"learned, frame by frame": S.LearnedSegmenter(**PREVIOUS), "learned": S.LearnedSegmenter(),
                "learned, no refinement": S.LearnedSegmenter(refine=False), "median": S.make_segmenter("median"),
                "mog2": S.make_segmenter("mog2")}
    for label, (video, tr) in clips.items():
        for name, seg in backends.items():
            sc = iou(seg.segment(video), tr)
            report.add(name, float(np.median(sc)), "median IoU", group=f"IoU against the truth: {label}",
                       baseline=None if name == "learned, frame by frame" else "learned, frame by frame",
                       min=float(sc.min()), mean=float(sc.mean()))
            print(f"  {label:<33s} {name:<24s} IoU {np.median(sc):.3f} / {sc.min():.3f} / {sc.mean():.3f}",
                  flush=True)
    return report.finish()


def iou(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-frame intersection over union (1 where both are empty). Shape: ``[T, H, W]`` twice → ``[T]``."""
    inter = (pred & truth).reshape(len(pred), -1).sum(1)
    union = (pred | truth).reshape(len(pred), -1).sum(1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def load_clip(shared: Path, key: str = "luma") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shared green-screen clip at :data:`SIZE` with its keyed alpha and truth."""
    return load_keyed_clip(shared / CLIP, SIZE, key)


if __name__ == "__main__":
    raise SystemExit(main())
