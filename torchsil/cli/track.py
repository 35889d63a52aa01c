"""``torchsil track``: a video (or masks) in, tracked 3D motion out (the paper's §5 real-video run).

    torchsil track --model runs/default/model.pt --video walk.mp4 --out walk.bvh --overlay walk_overlay.mp4
    torchsil track --model runs/default/model.pt --masks masks/ --out walk.bvh
    torchsil track --model runs/default/model.pt --frames shots/ --segmenter median --out walk.bvh
    torchsil track --onnx exports/default --video walk.mp4 --out walk.bvh        # no torch needed

Pipeline: read the video (or the images of ``--frames``, natural name order, one size) → the person segmenter
``--segmenter`` (:mod:`torchsil.runtime.segment`: ``learned``, the default where its models are installed, or
background subtraction ``median`` / ``mog2``; ``--background`` is a deprecated alias that still works and says so
on stderr) → silhouettes reframed as the training renders are framed →
:meth:`torchsil.tracking.tracker.Tracker.track` (or the ONNX runtime) →
decode → BVH on the model's skeleton. Next to ``--out X.bvh`` it writes ``X.npz`` (pose vectors, kernel activity,
flags, ``reprojection_iou``) and ``X.csv`` (one row per input frame). Every input frame gives one output frame:
frames without a silhouette coast on the dynamics and are flagged (``found = 0``, ``coasted = 1``).

With ``--onnx DIR`` and no ``--model`` nothing imports torch: the poses decode with
:class:`torchsil.runtime.PoseDecoder`, the BVH is written by :mod:`torchsil.runtime.bvh`, and the training framing
comes from meta.json (stored there by ``torchsil export``). ``--overlay`` draws the skeleton with torchsil's
renderer and needs ``--model`` (and torch). With both ``--model`` and ``--onnx`` they must come from the same model
(same pose layout, angle names, descriptor and kernel counts).

Quality: each tracked pose is rendered with the training renderer and compared with the normalised silhouette
the tracker saw (:func:`torchsil.tracking.quality.reprojection_iou`): ``reprojection_iou`` per frame (NaN, an empty
CSV cell, where a frame coasted; all NaN with one note on stderr under ``--onnx`` alone, which has no renderer), on
the overlay's text line, and summarised at the end (median, 10th percentile, fraction below 0.5). A run that looks
lost (:mod:`torchsil.runtime.quality`) is refused (exit 2, one line, before tracking) when no frame has a person or
when at least 90 % of the frames with a mask have one covering >= 85 % of the frame (or a box spanning >= 98 % of
its width and height); it is warned about (one line each on stderr, even with --quiet; the outputs are written)
when at least 90 % of the frames with a silhouette have a total kernel activity below the model's
``activity_floor``, or when the median reprojection IoU is below 0.3 (the model's own rendered test sequence
reaches about 0.8).

The BVH's root stays at the origin and its heading is relative to the camera (azimuth 0): a silhouette carries
neither the global position nor the camera's direction.

Checked before any work: the inputs exist, are files (or folders) of the right kind and can be read; no output
(BVH, .npz, .csv, overlay) is an input file; the output folders exist or can be created and are writable;
--fps (and a video's own rate) in [1, 1000]; --init finite and of shape [2, m]; --device available. Every output
is written atomically (:mod:`torchsil.runtime.atomic`): an interrupted run leaves the previous outputs as they
were. User errors print one line ``torchsil track: error: ...`` and exit with status 2.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from torchsil.cli._common import (CLIError, FPS_BOUNDS, check_device, check_fps, check_input_dir, check_input_file,
                                  check_not_overwriting, check_output_file, require_torch, say)
from torchsil.runtime import quality as Q
from torchsil.runtime import segment as S
from torchsil.runtime import video as V
from torchsil.runtime.atomic import atomic_path, atomic_write

__all__ = ["register", "run", "load_input", "read_frames", "training_framing", "TrackInput", "write_tables",
           "write_overlay",
           "project_skeleton", "skeleton_edges"]

_OVERLAY_FOURCC = {".mp4": "mp4v", ".avi": "MJPG", ".mov": "mp4v", ".mkv": "MJPG"}


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("track", help="track a video or a mask sequence; write BVH, .npz, .csv and an overlay",
                              description="Track a video (or a folder / .npz of masks) with a trained model or "
                                          "its ONNX export.")
    p.add_argument("--model", type=Path, help="model.pt written by torchsil train (optional with --onnx)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", type=Path, help="a video file from a static camera (any format OpenCV reads)")
    src.add_argument("--masks", type=Path, help="a folder of mask PNGs (name order) or an .npz with array 'masks'")
    src.add_argument("--frames", type=Path, help="a folder of images (.png .jpg ...; natural name order, as "
                                                 "'torchsil segment --frames'), all of one size")
    p.add_argument("--out", required=True, type=Path, help="output .bvh (the .npz and .csv go next to it)")
    p.add_argument("--onnx", type=Path, help="track with the exported ONNX graphs in this folder (onnxruntime)")
    p.add_argument("--overlay", type=Path, help="write an overlay video (.mp4 or .avi): frame, silhouette, skeleton")
    p.add_argument("--init", default="auto",
                   help="'auto' (paper §6: observation-only start, then forwards and backwards), or a .npy file "
                        "with the pose vectors [2, m] of frames 0 and 1")
    p.add_argument("--mode", choices=("auto", "offline", "online", "single"), default="auto",
                   help="offline: exact Viterbi over the K training examples nearest in z and their mirrors (the "
                        "whole video at once); online: fixed-lag beam of K hypotheses; single: the closed-loop "
                        "tracker; auto (default): offline when the model carries its training examples, else single")
    p.add_argument("--hypotheses", type=int, default=20,
                   help="K: offline, nearest training examples per frame; online, the beam width (default 20)")
    p.add_argument("--fps", type=float, help=f"frame rate, {FPS_BOUNDS[0]:g} to {FPS_BOUNDS[1]:g} "
                                             f"(default: the video's; 30 for masks)")
    p.add_argument("--max-frames", type=int, help="use only the first N frames")
    p.add_argument("--max-height", type=int, default=480,
                   help="downscale taller videos to this height before segmentation (default 480)")
    p.add_argument("--segmenter", choices=S.SEGMENTERS, default=None,
                   help=f"person segmenter for --video / --frames (default: {S.default_segmenter()}, i.e. "
                        f"'learned' where its models are installed; median / mog2: background subtraction, "
                        f"static camera only)")
    p.add_argument("--background", choices=("median", "mog2"), default=None,
                   help="deprecated alias of --segmenter median / mog2 (kept for old scripts; says so on stderr)")
    p.add_argument("--device", default="cpu", help="torch device of the --model tracker (cpu, cuda, cuda:N)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or stage messages")
    return p


@dataclass
class TrackInput:
    """What the tracker is fed, frame by frame (T = number of input frames).

    Attributes:
        masks: ``[T, H, W]`` bool full-frame silhouettes (all False where no person was found).
        found: ``[T]`` bool.
        fps: frame rate used for the BVH frame time.
        frames: ``[T, H, W, 3]`` uint8 BGR video frames, or ``None`` for mask input.
        source: the input path, for messages.
        segmenter: the segmenter's name (``None`` for mask input).
    """

    masks: np.ndarray
    found: np.ndarray
    fps: float
    frames: np.ndarray | None
    source: Path
    segmenter: str | None = None




def read_frames(folder: Path, max_frames: int | None = None, *, max_height: int | None = 480) -> np.ndarray:
    """The images of a folder as one clip, in the order and with the rules of ``torchsil segment --frames``.

    Args:
        folder: a folder of images (:func:`torchsil.cli.segment.list_frames`: natural name order).
        max_frames: keep only the first images.
        max_height: downscale taller images to this height (area interpolation, aspect kept), as
            :func:`torchsil.runtime.video.read_video` does.

    Returns:
        ``[T, H, W, 3]`` uint8 BGR frames.

    Raises:
        CLIError: no image, an unreadable image, or images of different sizes (naming the first odd one).
    """
    from torchsil.cli.segment import SegmentCLIError, _read_image, list_frames

    try:
        files = list_frames(folder)[:max_frames]
        frames = []
        for f in files:
            img = _read_image(f)
            if max_height is not None and img.shape[0] > max_height:
                width = max(1, int(round(img.shape[1] * max_height / img.shape[0])))
                img = cv2.resize(img, (width, max_height), interpolation=cv2.INTER_AREA)
            if frames and img.shape != frames[0].shape:
                raise CLIError(f"--frames images must all have one size: '{f.name}' is {img.shape[1]}x"
                               f"{img.shape[0]}, '{files[0].name}' {frames[0].shape[1]}x{frames[0].shape[0]}")
            frames.append(img)
    except SegmentCLIError as err:
        raise CLIError(str(err)) from None
    return np.stack(frames)


def load_input(video: Path | None, masks: Path | None, *, frames: Path | None = None, fps: float | None = None,
               max_frames: int | None = None, max_height: int | None = 480, segmenter: str | None = None,
               background: str | None = None, progress: bool = False) -> TrackInput:
    """Read the input and find the person in every frame.

    Args:
        video: a video file (exactly one of ``video``, ``masks``, ``frames``).
        masks: a folder of mask PNGs or an ``.npz`` (see :func:`torchsil.runtime.video.load_masks`).
        frames: a folder of images (:func:`read_frames`).
        fps: frame rate override (default: the video's, 30 for masks and frames).
        max_frames: keep only the first frames.
        max_height: downscale taller videos to this height first (``None``: full size).
        segmenter: ``"learned"``, ``"median"`` or ``"mog2"`` (:func:`torchsil.runtime.segment.make_segmenter`);
            ``None``: ``background`` if given, else :func:`torchsil.runtime.segment.default_segmenter`.
        background: deprecated alias of ``segmenter`` (``"median"`` or ``"mog2"``).
        progress: tqdm bar over frames.

    Returns:
        a :class:`TrackInput` with one entry per input frame.

    Raises:
        torchsil.runtime.video.VideoError: unreadable or empty input. torchsil.runtime.segment.SegmenterError:
        the learned segmenter's model files are missing.
    """
    if sum(v is not None for v in (video, masks, frames)) != 1:
        raise ValueError("exactly one of 'video', 'masks' and 'frames' must be given")
    if fps is not None:
        V._check_param("fps", fps, kind=(int, float), low=FPS_BOUNDS[0], high=FPS_BOUNDS[1])
    if masks is not None:
        m = V.load_masks(masks)
        if max_frames is not None:
            m = m[:max_frames]
        found = m.reshape(m.shape[0], -1).any(axis=1)
        return TrackInput(m, found, float(fps or 30.0), None, Path(masks))
    if background is not None and segmenter is not None and background != segmenter:
        raise ValueError(f"'background' ({background!r}) is a deprecated alias of 'segmenter' ({segmenter!r}): "
                         f"give one of them")
    name = segmenter or background or S.default_segmenter()
    seg = S.make_segmenter(name)
    if video is not None:
        clip, clip_fps = V.read_video(video, max_frames, max_height=max_height)
        source = Path(video)
    else:
        clip, clip_fps, source = read_frames(Path(frames), max_frames, max_height=max_height), 30.0, Path(frames)
    m = S.segment_frames(clip, seg, progress=progress)
    found = m.reshape(m.shape[0], -1).any(axis=1)
    return TrackInput(m, found, float(fps or clip_fps), clip, source, name)


def _training_camera(payload: dict):
    """The camera the model's training silhouettes were rendered with (train_config['image_size'], defaults else)."""
    from torchsil.render.camera import Camera

    size = int((payload.get("train_config") or {}).get("image_size", 128))
    return Camera(image_size=(size, size))


def _mean_pose(codec) -> "Any":
    """The pose vector of the codec's training-mean pose at heading 0: ``[1, 0, 0, 0, means...]``."""
    import torch

    x = torch.zeros(1, codec.dim, dtype=torch.float64)
    x[0, 0] = 1.0
    for k, (j, c) in enumerate(codec.channels):
        x[0, 4 + k] = codec.defaults[j, c]
    return x


def training_framing(codec, camera, views: int = 8) -> V.Framing:
    """Framing of the training renders, measured on the codec's mean pose rendered from ``views`` azimuths.

    The renders go through :func:`torchsil.render.dataset.build_silhouette_set`, the very path training uses, so the
    framing follows whatever the training renders do (today: the standing body's middle at the image centre and
    its stature at ``camera.fill`` of the image height).

    Args:
        codec: the model's :class:`torchsil.mocap.pose.PoseCodec` (skeleton + training means).
        camera: the training :class:`torchsil.render.camera.Camera`.
        views: evenly spaced azimuths.

    Returns:
        :func:`torchsil.runtime.video.measure_framing` of those renders: the ``fill`` and ``centre`` with which
        :func:`torchsil.runtime.video.normalise_silhouettes` frames video silhouettes like the training silhouettes.
    """
    import torch

    from torchsil.render.dataset import SequenceSpec, build_silhouette_set

    V._check_param("views", views, kind=int, low=1)
    motion = codec.decode(_mean_pose(codec).expand(views, -1).contiguous(), name="mean pose")
    az = torch.arange(views, dtype=torch.float64) * (360.0 / views)
    rendered = build_silhouette_set([SequenceSpec(motion, az)], codec, camera=camera, use_cache=False,
                                    progress=False)
    return V.measure_framing(rendered.masks.cpu().numpy())


def _x_names(angle_names: Sequence[str]) -> list[str]:
    """Column names of x: the heading pair, then the codec's angle names after the heading."""
    return ["heading_cos", "heading_sin"] + list(angle_names[1:])


def write_tables(out: Path, *, x: np.ndarray, activity: np.ndarray, found: np.ndarray, coasted: np.ndarray,
                 reinitialised: np.ndarray, start_frame: int, fps: float, names: Sequence[str],
                 transforms: np.ndarray, reprojection_iou: np.ndarray | None = None) -> tuple[Path, Path]:
    """Write ``out.npz`` and ``out.csv`` (one row per frame) beside the BVH, each atomically; return their paths.

    ``reprojection_iou`` ``[T]`` (:func:`torchsil.tracking.quality.reprojection_iou`; NaN where unknown, all NaN
    when ``None``) goes into the .npz and into the CSV column ``reprojection_iou`` (empty where NaN).
    """
    npz, csv_path = out.with_suffix(".npz"), out.with_suffix(".csv")
    total = activity.sum(axis=1)
    iou = np.full(x.shape[0], np.nan) if reprojection_iou is None else np.asarray(reprojection_iou, np.float64)
    if iou.shape != (x.shape[0],):
        raise ValueError(f"'reprojection_iou' must have shape [{x.shape[0]}], got {list(iou.shape)} instead")
    heading = np.degrees(np.arctan2(x[:, 1], x[:, 0]))
    with atomic_write(npz, "wb") as fh:
        np.savez(fh, x=x, activity=activity, total_activity=total, found=found, coasted=coasted,
                 reinitialised=reinitialised, start_frame=np.int64(start_frame), fps=np.float64(fps),
                 heading_deg=heading, x_names=np.array(names), transforms=transforms, reprojection_iou=iou)
    with atomic_write(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "time_s", "found", "coasted", "reinitialised", "total_activity",
                    "active_kernels", "reprojection_iou", "heading_deg", *names])
        active = (activity > 1e-6 * np.maximum(total[:, None], 1e-300)).sum(axis=1)
        for t in range(x.shape[0]):
            w.writerow([t, f"{t / fps:.6f}", int(found[t]), int(coasted[t]), int(reinitialised[t]),
                        f"{total[t]:.6g}", int(active[t]), f"{iou[t]:.4f}" if np.isfinite(iou[t]) else "",
                        f"{heading[t]:.4f}", *(f"{v:.6f}" for v in x[t])])
    return npz, csv_path


def _held_transforms(transforms: np.ndarray) -> np.ndarray:
    """Fill frames without a transform from the nearest frame that has one (for drawing coasted frames)."""
    ok = np.flatnonzero(np.isfinite(transforms[:, 0, 0]))
    if ok.size == 0:
        return transforms
    idx = np.arange(transforms.shape[0])
    nearest = ok[np.abs(idx[:, None] - ok[None, :]).argmin(axis=1)]
    return transforms[nearest]


def skeleton_edges(skeleton) -> list[tuple[int, int]]:
    """Bones as point-index pairs over :func:`torchsil.render.body.body_points` (joints, then sorted end sites)."""
    edges = [(p, j) for j, p in enumerate(skeleton.parents) if p >= 0]
    J = skeleton.num_joints
    edges += [(j, J + k) for k, j in enumerate(sorted(skeleton.end_sites))]
    return edges


def project_skeleton(motion, camera) -> np.ndarray:
    """Pixel positions of every body point in the training camera at azimuth 0, framed as the training renders.

    The camera looks at :func:`torchsil.render.silhouettes.standing_centre` and scales the body's stature to
    ``camera.fill``, as :func:`torchsil.render.dataset.build_silhouette_set` renders training silhouettes.

    Shape:
        ``[T, J + E, 2]`` (u, v) continuous pixel coordinates of the normalised image.
    """
    import torch

    from torchsil.render.body import body_model, body_points
    from torchsil.render.camera import project
    from torchsil.render.silhouettes import standing_centre

    up = motion.skeleton.up
    body = body_model(motion.skeleton)
    pts = body_points(motion)  # [T, P, 3]
    T = pts.shape[0]
    uv, _ = project(pts, standing_centre(pts, body, up), torch.zeros(T, dtype=pts.dtype, device=pts.device),
                    camera, up, body.stature)
    return uv.cpu().numpy()


def write_overlay(path: Path, inp: TrackInput, uv_norm: np.ndarray, transforms: np.ndarray,
                  edges: Sequence[tuple[int, int]], coasted: np.ndarray, reinitialised: np.ndarray,
                  total_activity: np.ndarray, *, progress: bool = False,
                  reprojection_iou: np.ndarray | None = None) -> Path:
    """Overlay video: the frame (or the mask in grey), the silhouette tinted, the tracked skeleton projected.

    The skeleton is projected into the normalised image by the training camera and mapped back to the frame by
    the inverse of the frame's normalisation (:func:`torchsil.runtime.video.normalisation_transforms`); frames without a
    silhouette use the nearest frame's mapping and are drawn in grey. The label shows the frame index, the total
    kernel activity and, where known, the reprojection IoU. Written to a temporary file, then renamed.
    """
    fourcc = _OVERLAY_FOURCC.get(path.suffix.lower())
    if fourcc is None:
        raise CLIError(f"overlay '{path}' must end in one of {sorted(_OVERLAY_FOURCC)}")
    T, H, W = inp.masks.shape
    with atomic_path(path) as tmp:  # the temporary file keeps the suffix: OpenCV picks the container by it
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*fourcc), float(inp.fps), (W, H))
        if not writer.isOpened():
            raise CLIError(f"overlay '{path}' cannot be written (OpenCV has no '{fourcc}' writer here, or the "
                           f"folder is not writable)")
        _draw_overlay(writer, inp, uv_norm, transforms, edges, coasted, reinitialised, total_activity, progress,
                      reprojection_iou)
    return path


def _draw_overlay(writer, inp: TrackInput, uv_norm, transforms, edges, coasted, reinitialised, total_activity,
                  progress: bool, iou: np.ndarray | None = None) -> None:
    T, H, W = inp.masks.shape
    held = _held_transforms(transforms)
    thick = max(1, int(round(H / 240)))
    frames: Any = range(T)
    if progress:
        from tqdm import tqdm
        frames = tqdm(frames, desc="overlay", unit="frame")
    try:
        for t in frames:
            if inp.frames is not None:
                img = inp.frames[t].copy()
            else:
                img = np.where(inp.masks[t][..., None], 110, 30).astype(np.uint8).repeat(3, axis=2)
            m = inp.masks[t]
            img[m] = (0.55 * img[m] + 0.45 * np.array([255, 160, 0])).astype(np.uint8)  # tint (BGR)
            if np.isfinite(held[t, 0, 0]):
                s, tu, tv = held[t, 0, 0], held[t, 0, 2], held[t, 1, 2]
                uv = (uv_norm[t] - np.array([tu, tv])) / s - 0.5  # normalised → frame, OpenCV pixel indices
                colour = (150, 150, 150) if coasted[t] else (0, 0, 255) if reinitialised[t] else (0, 255, 255)
                pts = np.round(uv).astype(np.int64)
                for a, b in edges:
                    cv2.line(img, tuple(int(v) for v in pts[a]), tuple(int(v) for v in pts[b]), colour, thick,
                             cv2.LINE_AA)
                for p in pts:
                    cv2.circle(img, (int(p[0]), int(p[1])), thick + 1, colour, -1, cv2.LINE_AA)
            label = f"{t:5d}  activity {total_activity[t]:.3g}" + (
                f"  IoU {iou[t]:.2f}" if iou is not None and np.isfinite(iou[t]) else "") + (
                "  coasting" if coasted[t] else "") + ("  re-init" if reinitialised[t] else "")
            cv2.putText(img, label, (8, 8 + 12 * thick), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * thick, (255, 255, 255),
                        thick, cv2.LINE_AA)
            writer.write(img)
    finally:
        writer.release()




def _load_init(spec: str, dim: int) -> str | np.ndarray:
    """``"auto"`` or the float64 array [2, dim] of a .npy file (finite), else CLIError naming --init."""
    if spec == "auto":
        return "auto"
    path = Path(spec)
    if path.is_dir() or not path.exists():
        raise CLIError(f"--init must be 'auto' or a .npy file of pose vectors [2, {dim}], got '{spec}'")
    check_input_file(path, "--init", ".npy file")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise CLIError(f"--init file '{path}' cannot be read as .npy: {err}") from None
    if not isinstance(arr, np.ndarray) or arr.shape != (2, dim) or not np.issubdtype(arr.dtype, np.floating):
        raise CLIError(f"--init file '{path}' must hold float pose vectors [2, {dim}], got "
                       f"{getattr(arr, 'dtype', type(arr).__name__)} {list(getattr(arr, 'shape', []))}")
    if not np.isfinite(arr).all():
        raise CLIError(f"--init file '{path}' must hold finite pose vectors [2, {dim}], got nan/inf")
    return arr.astype(np.float64)


def _open_onnx(folder: Path):
    """The :class:`~torchsil.runtime.OnnxTracker` of ``folder``; a missing, corrupt or mixed export as a CLIError."""
    check_input_dir(folder, "--onnx", "folder of exported ONNX graphs")
    from onnxruntime.capi.onnxruntime_pybind11_state import Fail, InvalidArgument, InvalidGraph, InvalidProtobuf

    from torchsil.runtime import OnnxTracker, RuntimeFormatError

    try:
        return OnnxTracker(folder)
    except (FileNotFoundError, RuntimeFormatError) as err:
        raise CLIError(f"--onnx '{folder}': {err}") from None
    except (Fail, InvalidArgument, InvalidGraph, InvalidProtobuf) as err:  # onnxruntime cannot load a graph
        msg = str(err).split("\n")[0][:300]
        raise CLIError(f"--onnx '{folder}': a graph file is not a loadable ONNX model ({msg})") from None
    except (KeyError, TypeError, ValueError) as err:  # meta.json of the right format with a missing/bad entry
        raise CLIError(f"--onnx '{folder}': meta.json is damaged ({type(err).__name__}: {err})") from None


def _check_same_model(trk, tracker, model: Path, onnx: Path) -> None:
    """The ONNX export and the model describe the same tracker (layout, names, sizes, codec means)."""
    meta = trk.meta
    mine = {"pose_dim": tracker.pose_dim, "obs_dim": tracker.regressor.obs_dim,
            "num_relevance": tracker.regressor.num_relevance, "angle_names": list(tracker.codec.angle_names)}
    for key, value in mine.items():
        if meta.get(key) != value:
            raise CLIError(f"--onnx '{onnx}' and --model '{model}' are not the same model ({key}: "
                           f"{_short(meta.get(key))} in meta.json, {_short(value)} in the model)")
    defaults = tracker.codec.defaults.detach().cpu().double().numpy()
    if not np.allclose(trk.decoder.defaults, defaults, rtol=1e-6, atol=1e-9):
        raise CLIError(f"--onnx '{onnx}' and --model '{model}' are not the same model (the codec's mean angles "
                       f"differ)")


def _short(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _probe_video_fps(path: Path) -> float | None:
    """The frame rate the container records (None if none), without decoding frames."""
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            return None
        fps = float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()
    return fps if np.isfinite(fps) and fps > 0 else None


def _framing_from_meta(meta: dict, onnx: Path) -> tuple[V.Framing, int] | None:
    fr, size = meta.get("framing"), meta.get("image_size")
    if fr is None and size is None:
        return None
    try:
        framing = V.Framing(float(fr["fill"]), float(fr["centre_u"]), float(fr["centre_v"]))
        size = int(size)
    except (KeyError, TypeError, ValueError) as err:
        raise CLIError(f"--onnx '{onnx}': meta.json 'framing'/'image_size' are damaged ({type(err).__name__}: "
                       f"{err})") from None
    if not (0 < framing.fill <= 1 and 0 <= framing.centre_u <= 1 and 0 <= framing.centre_v <= 1 and size >= 8):
        raise CLIError(f"--onnx '{onnx}': meta.json 'framing' {fr} / 'image_size' {size} are out of range")
    return framing, size


def run(args: argparse.Namespace) -> int:
    """Run ``track`` (see the module docstring); return the exit status."""
    try:
        return _run(args)
    except V.VideoError as err:
        raise CLIError(str(err)) from None


def _run(args: argparse.Namespace) -> int:
    quiet = bool(args.quiet)
    out: Path = args.out
    # ---- arguments, no I/O
    if args.model is None and args.onnx is None:
        raise CLIError("one of --model and --onnx is required")
    if args.hypotheses < 1:
        raise CLIError(f"--hypotheses must be at least 1, got {args.hypotheses}")
    if out.suffix.lower() != ".bvh":
        raise CLIError(f"--out must name a .bvh file, got '{out}'")
    if args.max_frames is not None and args.max_frames < 1:
        raise CLIError(f"--max-frames must be at least 1, got {args.max_frames}")
    if args.max_height is not None and args.max_height < 8:
        raise CLIError(f"--max-height must be at least 8, got {args.max_height}")
    check_fps(args.fps)
    if args.overlay is not None and args.overlay.suffix.lower() not in _OVERLAY_FOURCC:
        raise CLIError(f"--overlay '{args.overlay}' must end in one of {sorted(_OVERLAY_FOURCC)}")
    if args.overlay is not None and args.model is None:
        raise CLIError("--overlay draws the skeleton with torchsil's renderer: it needs --model (and torch)")
    # ---- inputs readable, outputs writable and distinct from the inputs
    segmenter = _segmenter_choice(args)
    if args.model is not None:
        check_input_file(args.model, "--model", "model.pt file")
    if args.video is not None:
        check_input_file(args.video, "--video", "video file")
    elif args.frames is not None:
        check_input_dir(args.frames, "--frames", "folder of images")
    elif args.masks.is_dir():
        check_input_dir(args.masks, "--masks")
    else:
        check_input_file(args.masks, "--masks", "folder of PNGs or an .npz file")
    init_path = None if args.init == "auto" else Path(args.init)
    outputs = {"--out": [out, out.with_suffix(".npz"), out.with_suffix(".csv")]}
    if args.overlay is not None:
        outputs["--overlay"] = [args.overlay]
    check_not_overwriting(outputs, {"--video": args.video, "--masks": args.masks, "--frames": args.frames,
                                    "--model": args.model, "--onnx": args.onnx, "--init": init_path})
    for flag, paths in outputs.items():
        for p in paths:
            check_output_file(p, flag)
    if args.video is not None and args.fps is None:
        video_fps = _probe_video_fps(args.video)
        if video_fps is not None and not FPS_BOUNDS[0] <= video_fps <= FPS_BOUNDS[1]:
            raise CLIError(f"--video '{args.video}' records {video_fps:g} fps, outside {FPS_BOUNDS[0]:g} .. "
                           f"{FPS_BOUNDS[1]:g}: give the real rate with --fps")
    # ---- models
    onnx_tracker = _open_onnx(args.onnx) if args.onnx is not None else None
    tracker = payload = None
    if args.model is not None:
        require_torch("--model")
        check_device(args.device)
        from torchsil.cli.export import load_checked_model

        say(quiet, f"model {args.model}")
        payload, tracker = load_checked_model(args.model)
        tracker = tracker.to(args.device)
        if onnx_tracker is not None:
            _check_same_model(onnx_tracker, tracker, args.model, args.onnx)
    pose_dim = tracker.pose_dim if tracker is not None else onnx_tracker.pose_dim
    init = _load_init(args.init, pose_dim)
    framing_size = None
    if onnx_tracker is not None:
        framing_size = _framing_from_meta(onnx_tracker.meta, args.onnx)
        if framing_size is None and tracker is None:
            raise CLIError(f"--onnx '{args.onnx}': meta.json has no 'framing' (written by 'torchsil export'; this "
                           f"folder comes from export_onnx alone): export again, or pass --model too")

    # ---- input
    say(quiet, f"input {args.video or args.masks or args.frames}" + (f", segmenter {segmenter}" if args.masks is None
                                                                      else ""))
    clock = _Stages()
    with clock("input"):
        try:
            inp = load_input(args.video, args.masks, frames=args.frames, fps=args.fps, max_frames=args.max_frames,
                             max_height=args.max_height, segmenter=segmenter, progress=not quiet)
        except S.SegmenterError as err:
            raise CLIError(f"--segmenter {segmenter}: {err}") from None
    T = inp.masks.shape[0]
    if T < 2:
        raise CLIError(f"'{inp.source}' has {T} frame; tracking needs at least 2 frames")
    check_fps(inp.fps, "the input's frame rate")
    _refuse_lost_masks(inp)
    say(quiet, f"{T} frames at {inp.fps:g} fps, person found in {int(inp.found.sum())}")

    # ---- framing, tracking
    clock.start("framing")
    camera = _training_camera(payload) if payload is not None else None
    if framing_size is not None:
        framing, size = framing_size
    else:
        framing, size = training_framing(tracker.codec, camera), camera.image_size[0]
    centre = (framing.centre_u, framing.centre_v)
    norm = V.normalise_silhouettes(inp.masks, inp.found, size, framing.fill, centre=centre)
    transforms = V.normalisation_transforms(inp.masks, inp.found, size, framing.fill, centre=centre)
    clock.stop()

    say(quiet, "tracking" + (f" with ONNX graphs in {args.onnx}" if args.onnx else ""))
    clock.start("track")
    try:
        if onnx_tracker is not None:
            res = onnx_tracker.track(norm, init, mode=args.mode, hypotheses=args.hypotheses)
            x, activity = np.asarray(res.x, np.float64), np.asarray(res.activity, np.float64)
            reinit, coasted = np.asarray(res.reinitialised, bool), np.asarray(res.coasted, bool)
        else:
            import torch

            init_t = init if isinstance(init, str) else torch.as_tensor(init, dtype=torch.float32,
                                                                        device=args.device)
            res = tracker.track(norm, init_t, mode=args.mode, hypotheses=args.hypotheses)
            x, activity = res.x.double().cpu().numpy(), res.activity.double().cpu().numpy()
            reinit, coasted = res.reinitialised.cpu().numpy(), res.coasted.cpu().numpy()
        start = int(res.start_frame)
    except ValueError as err:  # e.g. no two consecutive frames with a usable silhouette
        raise CLIError(f"cannot track '{inp.source}': {err}") from None
    if x.shape[0] != T:
        raise RuntimeError(f"the tracker returned {x.shape[0]} frames for {T} input frames")
    clock.stop()

    # ---- quality: the tracked pose rendered back against the silhouette the tracker saw
    with clock("reprojection"):
        iou = _reprojection_iou(tracker, x, norm, camera, framing, args.device)

    # ---- outputs (each atomic)
    out.parent.mkdir(parents=True, exist_ok=True)
    clock.start("write")
    motion = None
    try:
        if tracker is not None:
            import torch

            from torchsil.mocap.bvh import save_bvh

            codec = tracker.codec
            motion = codec.decode(torch.as_tensor(x), camera_azimuth_deg=0.0, frame_time=1.0 / inp.fps,
                                  name=inp.source.stem)
            save_bvh(motion, out)
            names = _x_names(codec.angle_names)
        else:
            from torchsil.runtime.bvh import BVHHierarchy, write_bvh

            dec = onnx_tracker.decoder
            euler = dec.euler(x, 0.0)
            try:
                hierarchy = BVHHierarchy.from_codec_json(onnx_tracker.meta["codec"])
            except ValueError as err:
                raise CLIError(f"--onnx '{args.onnx}': meta.json 'codec': {err}") from None
            write_bvh(out, hierarchy, np.zeros((T, 3)), euler, 1.0 / inp.fps, name=inp.source.stem)
            names = _x_names(dec.angle_names)
        npz, csv_path = write_tables(out, x=x, activity=activity, found=inp.found, coasted=coasted,
                                     reinitialised=reinit, start_frame=start, fps=inp.fps, names=names,
                                     transforms=transforms, reprojection_iou=iou)
    except OSError as err:
        raise CLIError(f"cannot write outputs next to '{out}': {err}") from None
    clock.stop()
    say(quiet, f"wrote {out}, {npz.name}, {csv_path.name} ({T} frames, started at frame {start}, "
               f"{int(coasted.sum())} coasted, {int(reinit.sum())} re-initialised)")
    if args.overlay is not None:
        args.overlay.parent.mkdir(parents=True, exist_ok=True)
        uv = project_skeleton(motion, camera)
        try:
            with clock("overlay"):
                write_overlay(args.overlay, inp, uv, transforms, skeleton_edges(tracker.codec.skeleton), coasted,
                              reinit, activity.sum(axis=1), progress=not quiet, reprojection_iou=iou)
        except OSError as err:
            raise CLIError(f"cannot write --overlay '{args.overlay}': {err}") from None
        say(quiet, f"wrote {args.overlay}")
    # ---- summary and warnings (the outputs are written either way)
    floor = float((tracker or onnx_tracker).config.activity_floor)
    say(quiet, Q.format_iou_summary(Q.iou_summary(iou)) + f"; times: {clock}")
    for w in Q.check_track(inp.found, activity.sum(axis=1), iou, activity_floor=floor):
        warn(f"{w}" + (f"; try another --segmenter than '{inp.segmenter}'" if inp.segmenter else
                       "; check the masks (255 = person)"))
    return 0


def warn(msg: str) -> None:
    """One warning line on stderr (printed even with --quiet): ``torchsil track: warning: ...``."""
    print(f"torchsil track: warning: {msg}", file=sys.stderr, flush=True)


def _segmenter_choice(args: argparse.Namespace) -> str:
    """--segmenter, or the deprecated --background (with a note on stderr), or the default segmenter."""
    if args.masks is not None and (args.segmenter or args.background):
        flag = "--segmenter" if args.segmenter else "--background"
        raise CLIError(f"{flag} finds the person in --video or --frames; --masks are used as they are: drop {flag}")
    if args.background is not None:
        if args.segmenter is not None and args.segmenter != args.background:
            raise CLIError(f"--background {args.background} (deprecated) contradicts --segmenter {args.segmenter}: "
                           f"give --segmenter alone")
        warn(f"--background is deprecated and will be removed: use --segmenter {args.background}")
        return args.background
    return args.segmenter or S.default_segmenter()


def _refuse_lost_masks(inp: TrackInput) -> None:
    """CLIError when the masks cannot hold a person (:func:`torchsil.runtime.quality.check_masks`)."""
    problem = Q.check_masks(inp.masks, inp.found)
    if problem is None:
        return
    if inp.segmenter is not None:
        others = [n for n in S.SEGMENTERS if n != inp.segmenter]
        hint = f"the '{inp.segmenter}' segmenter failed here: try --segmenter {' or '.join(others)}"
    else:
        hint = "the masks must be white (255) on the person only"
    raise CLIError(f"'{inp.source}': {problem}; {hint}")


_IOU_NOTE = ("reprojection IoU needs torch's renderer (--model): written as NaN")


def _reprojection_iou(tracker, x: np.ndarray, norm: np.ndarray, camera, framing: V.Framing,
                      device: str = "cpu") -> np.ndarray:
    """Per-frame reprojection IoU (:func:`torchsil.tracking.quality.reprojection_iou`) of the track against the
    normalised silhouettes; all NaN, with one note on stderr, without torch (``--onnx`` alone)."""
    if tracker is None:
        warn(_IOU_NOTE)
        return np.full(x.shape[0], np.nan)
    import torch

    from torchsil.tracking.quality import reprojection_iou

    iou = reprojection_iou(tracker, torch.as_tensor(x, device=device), torch.as_tensor(norm, device=device),
                           camera=camera, framing=(framing.fill, framing.centre_u, framing.centre_v))
    return iou.cpu().numpy()


class _Stages:
    """Wall-clock seconds per stage, as ``input 3.1 s, track 2.0 s, ...``."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}
        self._name: str | None = None
        self._t0 = 0.0

    def start(self, name: str) -> None:
        self._name, self._t0 = name, time.perf_counter()

    def stop(self) -> None:
        if self._name is not None:
            self.times[self._name] = self.times.get(self._name, 0.0) + time.perf_counter() - self._t0
            self._name = None

    @contextlib.contextmanager
    def __call__(self, name: str):
        self.start(name)
        try:
            yield
        finally:
            self.stop()

    def __str__(self) -> str:
        return ", ".join(f"{k} {v:.1f} s" for k, v in self.times.items())
