"""Reading a video, a folder of images' worth of frames, or masks somebody else segmented.

- :func:`read_video` decodes a file with OpenCV into ``uint8 [T, H, W, 3]`` BGR frames (optionally downscaled).
- :func:`load_masks` reads masks somebody else segmented (a folder of PNGs in natural name order, or an ``.npz``).

The rest of the front end lives beside it: :mod:`torchsil.runtime.background` finds the person by background
subtraction (the paper's §5 "naive background subtraction"), :mod:`torchsil.runtime.segment` with a learned
segmenter, and :mod:`torchsil.runtime.framing` frames the silhouettes as the training renders are framed.

This module uses numpy and OpenCV only and never imports torch: the torch-free ONNX runtime uses it too.
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from torchsil.runtime.checks import check_param as _check_param

__all__ = ["VideoError", "read_video", "load_masks"]

_PNG_SUFFIXES = (".png",)


class VideoError(ValueError):
    """A video or mask source cannot be used: missing, unreadable, empty or inconsistent. The message names it."""


def read_video(path: str | Path, max_frames: int | None = None, *, max_height: int | None = None,
               default_fps: float = 30.0) -> tuple[np.ndarray, float]:
    """Decode a video file into memory.

    Args:
        path: any container and codec the installed OpenCV (FFmpeg backend) can read.
        max_frames: read at most this many frames from the start (``None``: all).
        max_height: if given and the video is taller, every frame is downscaled (area interpolation, aspect
            kept) to this height as it is read; silhouettes need far fewer pixels than HD video has.
        default_fps: frame rate returned, with a warning, when the container does not record one.

    Returns:
        ``(frames, fps)``: ``uint8`` BGR frames and the frame rate in frames per second.

    Shape:
        frames ``[T, H, W, 3]`` with ``T >= 1``.

    Raises:
        VideoError: the file is missing, cannot be opened, or yields no frame (the message names the path).

    Implements no paper equation (input side of the paper's real-video experiment, §5).
    """
    path = Path(path)
    if max_frames is not None:
        _check_param("max_frames", max_frames, kind=int, low=1)
    if max_height is not None:
        _check_param("max_height", max_height, kind=int, low=8)
    _check_param("default_fps", default_fps, kind=(int, float), low=0.0, low_open=True)
    if not path.exists():
        raise VideoError(f"video '{path}' does not exist")
    if not path.is_file():
        raise VideoError(f"video '{path}' is not a file")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise VideoError(f"video '{path}' cannot be opened by OpenCV (not a video, or an unsupported codec)")
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        frames: list[np.ndarray] = []
        while max_frames is None or len(frames) < max_frames:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            if frame.ndim == 2:
                frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
            elif frame.shape[2] == 4:
                frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
            if max_height is not None and frame.shape[0] > max_height:
                width = max(1, int(round(frame.shape[1] * max_height / frame.shape[0])))
                frame = cv2.resize(frame, (width, max_height), interpolation=cv2.INTER_AREA)
            frames.append(frame)
    finally:
        cap.release()
    if not frames:
        raise VideoError(f"video '{path}' contains no readable frame")
    if not np.isfinite(fps) or fps <= 0.0:
        warnings.warn(f"video '{path}' records no frame rate; assuming {default_fps} fps", stacklevel=2)
        fps = float(default_fps)
    return np.stack(frames), fps


def _natural_key(name: str) -> list[Any]:
    """Sort key that orders 'frame2' before 'frame10' (digit runs compare as numbers)."""
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", name)]


def _mask_from_image(img: np.ndarray, threshold: int) -> np.ndarray:
    """Foreground of one decoded mask image: grey > threshold; colour: any channel; RGBA: alpha unless opaque."""
    if img.ndim == 2:
        return img > threshold
    if img.shape[2] == 4:
        alpha = img[..., 3]
        if alpha.min() != alpha.max():
            return alpha > threshold
        img = img[..., :3]
    return (img > threshold).any(axis=2)


def load_masks(path: str | Path, *, threshold: int = 0) -> np.ndarray:
    """Read silhouettes segmented elsewhere.

    Args:
        path: either a folder of mask PNGs, taken in natural name order ("f2.png" before "f10.png"), or an
            ``.npz`` file holding an array ``masks`` ``[T, H, W]`` (bool or numbers; nonzero = foreground).
        threshold: a PNG pixel is foreground when its value exceeds this (``0``: nonzero is foreground). Grey
            PNGs use their value, colour PNGs any channel, RGBA PNGs their alpha channel unless it is constant.
            16-bit PNGs are compared as read.

    Returns:
        bool masks, row 0 at the top.

    Shape:
        ``[T, H, W]`` with ``T >= 1``.

    Raises:
        VideoError: missing path, folder with no PNG, unreadable PNG, PNGs of different sizes, ``.npz`` without a
            ``masks`` array or with one of the wrong shape, or zero frames. The message names the file.
    """
    path = Path(path)
    _check_param("threshold", threshold, kind=int, low=0)
    if not path.exists():
        raise VideoError(f"masks '{path}' do not exist")
    if path.is_dir():
        files = sorted((p for p in path.iterdir() if p.is_file() and p.suffix.lower() in _PNG_SUFFIXES),
                       key=lambda p: _natural_key(p.name))
        if not files:
            raise VideoError(f"mask folder '{path}' holds no .png file")
        masks: list[np.ndarray] = []
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise VideoError(f"mask '{f}' cannot be read as an image")
            m = _mask_from_image(img, threshold)
            if masks and m.shape != masks[0].shape:
                raise VideoError(f"mask '{f}' is {m.shape[1]}x{m.shape[0]} (WxH) but '{files[0].name}' is "
                                 f"{masks[0].shape[1]}x{masks[0].shape[0]}: all masks must have one size")
            masks.append(m)
        return np.stack(masks)
    if path.suffix.lower() != ".npz":
        raise VideoError(f"masks '{path}' must be a folder of PNGs or an .npz file")
    try:
        with np.load(path, allow_pickle=False) as data:
            if "masks" not in data.files:
                raise VideoError(f"masks file '{path}' has no array 'masks' (it has {sorted(data.files)})")
            arr = np.asarray(data["masks"])
    except VideoError:
        raise
    except Exception as err:  # zipfile / pickle / format errors: one message naming the file
        raise VideoError(f"masks file '{path}' cannot be read as .npz: {err}") from err
    if arr.ndim != 3:
        raise VideoError(f"masks file '{path}': array 'masks' must have shape [T, H, W], got {list(arr.shape)}")
    if arr.shape[0] == 0 or arr.shape[1] == 0 or arr.shape[2] == 0:
        raise VideoError(f"masks file '{path}': array 'masks' is empty (shape {list(arr.shape)})")
    if not (arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.number)):
        raise VideoError(f"masks file '{path}': array 'masks' must be bool or numeric, got {arr.dtype}")
    return arr != 0
