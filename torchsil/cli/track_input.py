"""``torchsil track``'s input stage: a video, a folder of frames or masks in, the person found in every frame.

:func:`load_input` reads the input (:mod:`torchsil.runtime.video`) and runs the person segmenter
(:mod:`torchsil.runtime.segment`) over the frames; :class:`TrackInput` is what the tracker is then fed.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from torchsil.cli._common import CLIError, FPS_BOUNDS
from torchsil.cli.segment import SegmentCLIError, _read_image, list_frames
from torchsil.runtime import segment as S
from torchsil.runtime import video as V
from torchsil.runtime.checks import check_param

__all__ = ["TrackInput", "load_input", "read_frames"]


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
        check_param("fps", fps, kind=(int, float), low=FPS_BOUNDS[0], high=FPS_BOUNDS[1])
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
