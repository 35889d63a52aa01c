"""``torchsil track``'s outputs: the per-frame tables (``.npz``, ``.csv``) and the overlay video.

The BVH itself is written by :func:`torchsil.runtime.bvh.write_bvh` from the backend's decoded poses. The tables are
written atomically (:mod:`torchsil.runtime.atomic`); the overlay goes to the path it is given (the caller's
temporary name), in a second streaming pass over the input.
"""
from __future__ import annotations

import contextlib
import csv
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from torchsil.cli._common import CLIError
from torchsil.cli.track_input import TrackInput, frames_again
from torchsil.runtime.atomic import OutputSet, check_lines, check_npz, output_set

__all__ = ["OVERLAY_FOURCC", "write_tables", "write_overlay"]

OVERLAY_FOURCC = {".mp4": "mp4v", ".avi": "MJPG", ".mov": "mp4v", ".mkv": "MJPG"}


def write_tables(out: Path, *, x: np.ndarray, activity: np.ndarray, found: np.ndarray, coasted: np.ndarray,
                 reinitialised: np.ndarray, start_frame: int, fps: float, names: Sequence[str],
                 transforms: np.ndarray, reprojection_iou: np.ndarray | None = None,
                 outs: OutputSet | None = None) -> tuple[Path, Path]:
    """Write ``out.npz`` and ``out.csv`` (one row per frame) beside the BVH; return their (final) paths.

    ``reprojection_iou`` ``[T]`` (:func:`torchsil.tracking.quality.reprojection_iou`; NaN where unknown, all NaN
    when ``None``) goes into the .npz and into the CSV column ``reprojection_iou`` (empty where NaN).

    Both are written to the temporaries of ``outs`` (the run's :func:`~torchsil.runtime.atomic.output_set`, which
    renames them in with the BVH and the overlay) or, without one, to an output set of their own; each is read back
    (the .npz reopened, the CSV's lines counted). A write error is an
    :class:`~torchsil.runtime.atomic.OutputError` naming the file.
    """
    npz, csv_path = out.with_suffix(".npz"), out.with_suffix(".csv")
    total = activity.sum(axis=1)
    iou = np.full(x.shape[0], np.nan) if reprojection_iou is None else np.asarray(reprojection_iou, np.float64)
    if iou.shape != (x.shape[0],):
        raise ValueError(f"'reprojection_iou' must have shape [{x.shape[0]}], got {list(iou.shape)} instead")
    heading = np.degrees(np.arctan2(x[:, 1], x[:, 0]))
    arrays = dict(x=x, activity=activity, total_activity=total, found=found, coasted=coasted,
                  reinitialised=reinitialised, start_frame=np.int64(start_frame), fps=np.float64(fps),
                  heading_deg=heading, x_names=np.array(names), transforms=transforms, reprojection_iou=iou)
    with contextlib.ExitStack() as own:
        if outs is None:
            outs = own.enter_context(output_set([npz, csv_path]))
        with outs.writing(npz) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
            check_npz(tmp, arrays)
        with outs.writing(csv_path) as tmp:
            with open(tmp, "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["frame", "time_s", "found", "coasted", "reinitialised", "total_activity",
                            "active_kernels", "reprojection_iou", "heading_deg", *names])
                active = (activity > 1e-6 * np.maximum(total[:, None], 1e-300)).sum(axis=1)
                for t in range(x.shape[0]):
                    w.writerow([t, f"{t / fps:.6f}", int(found[t]), int(coasted[t]), int(reinitialised[t]),
                                f"{total[t]:.6g}", int(active[t]), f"{iou[t]:.4f}" if np.isfinite(iou[t]) else "",
                                f"{heading[t]:.4f}", *(f"{v:.6f}" for v in x[t])])
            check_lines(tmp, x.shape[0] + 1)
    return npz, csv_path


def _held_transforms(transforms: np.ndarray) -> np.ndarray:
    """Fill frames without a transform from the nearest frame that has one (for drawing coasted frames)."""
    ok = np.flatnonzero(np.isfinite(transforms[:, 0, 0]))
    if ok.size == 0:
        return transforms
    idx = np.arange(transforms.shape[0])
    nearest = ok[np.abs(idx[:, None] - ok[None, :]).argmin(axis=1)]
    return transforms[nearest]


def write_overlay(path: Path, inp: TrackInput, uv_norm: np.ndarray, transforms: np.ndarray,
                  edges: Sequence[tuple[int, int]], coasted: np.ndarray, reinitialised: np.ndarray,
                  total_activity: np.ndarray, *, progress: bool = False,
                  reprojection_iou: np.ndarray | None = None) -> Path:
    """Overlay video: the frame (or the mask in grey), the silhouette tinted, the tracked skeleton projected.

    The skeleton is projected into the normalised image by the training camera and mapped back to the frame by
    the inverse of the frame's normalisation (:func:`torchsil.runtime.framing.normalisation_transforms`); frames
    without a silhouette use the nearest frame's mapping and are drawn in grey. The label shows the frame index, the
    total kernel activity and, where known, the reprojection IoU.

    A second streaming pass: the frames are decoded again (``inp.clip``), one at a time, and the masks come from
    ``inp.masks`` (:class:`~torchsil.cli.track_input.PackedMasks`: :func:`~torchsil.cli.track_input.load_input` with
    ``keep_masks=True``). Written directly to ``path`` (its suffix picks the container): the caller writes to a
    temporary name and commits it with the run's other outputs.

    Raises:
        CLIError: an unknown suffix, no writer for it, or an input read without its masks.
    """
    fourcc = OVERLAY_FOURCC.get(path.suffix.lower())
    if fourcc is None:
        raise CLIError(f"overlay '{path}' must end in one of {sorted(OVERLAY_FOURCC)}")
    if inp.masks is None:
        raise CLIError("the overlay needs the full-frame masks: read the input with keep_masks=True")
    H, W = inp.frame_size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), float(inp.fps), (W, H))
    if not writer.isOpened():
        raise CLIError(f"overlay '{path}' cannot be written (OpenCV has no '{fourcc}' writer here, or the "
                       f"folder is not writable)")
    _draw_overlay(writer, inp, uv_norm, transforms, edges, coasted, reinitialised, total_activity, progress,
                  reprojection_iou)
    return path


def _draw_overlay(writer, inp: TrackInput, uv_norm, transforms, edges, coasted, reinitialised, total_activity,
                  progress: bool, iou: np.ndarray | None = None) -> None:
    T = len(inp)
    H = inp.frame_size[0]
    held = _held_transforms(transforms)
    thick = max(1, int(round(H / 240)))
    frames: Any = frames_again(inp)
    if progress:
        from tqdm import tqdm
        frames = tqdm(frames, desc="overlay", unit="frame", total=T)
    t = -1
    try:
        for t, frame in enumerate(frames):
            if t >= T:
                break
            m = inp.masks[t]
            if frame is not None:
                img = frame
            else:
                img = np.where(m[..., None], 110, 30).astype(np.uint8).repeat(3, axis=2)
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
    if t + 1 < T:
        raise CLIError(f"'{inp.source}' gave {t + 1} frames when read again for the overlay, {T} the first time")
