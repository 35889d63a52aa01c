"""Reading a video, a folder of images' worth of frames, or masks somebody else segmented.

- :class:`VideoClip` is a video file as a re-iterable clip: each pass decodes it afresh, one frame at a time (so
  a pass over a long video holds one frame), with :meth:`~VideoClip.count` and :meth:`~VideoClip.sample` stepping
  over the frames they do not need undecoded; :func:`iter_video` is one such pass.
- :func:`read_video` decodes a file with OpenCV into ``uint8 [T, H, W, 3]`` BGR frames (optionally downscaled): the
  whole clip in memory, for short clips and tests.
- :func:`iter_masks` / :func:`load_masks` read masks somebody else segmented (a folder of PNGs in natural name
  order, or an ``.npz``), one at a time or stacked.

The rest of the front end lives beside it: :mod:`torchsil.runtime.background` finds the person by background
subtraction (the paper's §5 "naive background subtraction"), :mod:`torchsil.runtime.segment` with a learned
segmenter, and :mod:`torchsil.runtime.framing` frames the silhouettes as the training renders are framed.

This module uses numpy and OpenCV only and never imports torch: the torch-free ONNX runtime uses it too.
"""
from __future__ import annotations

import contextlib
import re
import warnings
from pathlib import Path
from typing import Any, Iterator, Sequence

import cv2
import numpy as np

from torchsil.runtime.checks import check_param as _check_param

__all__ = ["VideoError", "VideoClip", "iter_video", "read_video", "iter_masks", "load_masks"]

_PNG_SUFFIXES = (".png",)


class VideoError(ValueError):
    """A video or mask source cannot be used: missing, unreadable, empty or inconsistent. The message names it."""


def _prepare(frame: np.ndarray, max_height: int | None) -> np.ndarray:
    """A decoded frame as uint8 BGR ``[H, W, 3]``, downscaled (area, aspect kept) to ``max_height`` when taller."""
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    elif frame.shape[2] == 4:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    if max_height is not None and frame.shape[0] > max_height:
        width = max(1, int(round(frame.shape[1] * max_height / frame.shape[0])))
        frame = cv2.resize(frame, (width, max_height), interpolation=cv2.INTER_AREA)
    return frame


class VideoClip:
    """A video file as a re-iterable clip: each ``iter()`` decodes it afresh from the first frame, one at a time.

    Nothing is kept between frames, so a pass over a clip of any length holds one frame. The file is opened and
    its frame rate read when the clip is made (errors at once); frames are decoded only when iterated.

    Args:
        path: any container and codec the installed OpenCV (FFmpeg backend) can read.
        max_frames: at most this many frames from the start (``None``: all).
        max_height: if given and the video is taller, every frame is downscaled (area interpolation, aspect
            kept) to this height as it is read.
        default_fps: frame rate used, with a warning, when the container does not record one.

    Attributes:
        fps: the frame rate in frames per second.

    Raises:
        VideoError: the file is missing, cannot be opened, or yields no frame (the message names the path).

    Example:
        >>> import tempfile, os
        >>> path = os.path.join(tempfile.mkdtemp(), "c.avi")
        >>> wr = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
        >>> for t in range(5):
        ...     _ = wr.write(np.full((48, 64, 3), 40 * t, np.uint8))
        >>> wr.release()
        >>> clip = VideoClip(path, max_frames=4)
        >>> [f.shape for f in clip][:1], clip.count(), clip.sample([0, 3]).shape
        ([(48, 64, 3)], 4, (2, 48, 64, 3))
    """

    def __init__(self, path: str | Path, max_frames: int | None = None, *, max_height: int | None = None,
                 default_fps: float = 30.0) -> None:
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
        self.path, self.max_frames, self.max_height = path, max_frames, max_height
        cap = self._open()
        try:
            fps = float(cap.get(cv2.CAP_PROP_FPS))
        finally:
            cap.release()
        if not np.isfinite(fps) or fps <= 0.0:
            warnings.warn(f"video '{path}' records no frame rate; assuming {default_fps} fps", stacklevel=2)
            fps = float(default_fps)
        self.fps = fps

    def __repr__(self) -> str:
        return f"VideoClip('{self.path}', max_frames={self.max_frames}, max_height={self.max_height})"

    def _open(self) -> Any:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise VideoError(f"video '{self.path}' cannot be opened by OpenCV (not a video, or an unsupported codec)")
        return cap

    def _frames(self, keep: Any = None) -> Iterator[tuple[int, np.ndarray | None]]:
        """``(index, frame)`` in order; ``keep(t)`` False: the frame is skipped undecoded (``None``)."""
        cap = self._open()
        try:
            t = 0
            while self.max_frames is None or t < self.max_frames:
                if keep is None or keep(t):
                    ok, frame = cap.read()
                    if not ok or frame is None:
                        break
                    yield t, _prepare(frame, self.max_height)
                else:
                    if not cap.grab():
                        break
                    yield t, None
                t += 1
        finally:
            cap.release()
        if t == 0:
            raise VideoError(f"video '{self.path}' contains no readable frame")

    def __iter__(self) -> Iterator[np.ndarray]:
        """The frames, uint8 BGR ``[H, W, 3]``, decoded one at a time from the first."""
        for _, frame in self._frames():
            yield frame  # type: ignore[misc]

    def count(self) -> int:
        """The number of frames (within ``max_frames``), by stepping through the file without converting frames
        (the container's own frame count is often off by one)."""
        n = 0
        for n, _ in self._frames(lambda t: False):
            pass
        return n + 1

    def sample(self, indices: Sequence[int]) -> np.ndarray:
        """The frames at ``indices`` (increasing), ``[n, H, W, 3]``; the others are stepped over undecoded.

        Raises:
            VideoError: an index lies beyond the last frame.
        """
        wanted = sorted({int(i) for i in indices})
        if not wanted or list(map(int, indices)) != wanted or wanted[0] < 0:
            raise ValueError(f"The 'indices' parameter must be increasing, distinct and >= 0, got {list(indices)} "
                             f"instead")
        want = set(wanted)
        out = []
        with contextlib.closing(self._frames(lambda t: t in want)) as frames:
            for t, frame in frames:
                if frame is not None:
                    out.append(frame)
                if t >= wanted[-1]:
                    break
        if len(out) != len(wanted):
            raise VideoError(f"video '{self.path}' has no frame {wanted[len(out)]}")
        return np.stack(out)


def iter_video(path: str | Path, max_frames: int | None = None, *, max_height: int | None = None
               ) -> Iterator[np.ndarray]:
    """The frames of a video file one at a time (uint8 BGR ``[H, W, 3]``), as :class:`VideoClip` decodes them.

    The file is checked when this is called; frames are decoded as they are taken.
    """
    return iter(VideoClip(path, max_frames, max_height=max_height))


def read_video(path: str | Path, max_frames: int | None = None, *, max_height: int | None = None,
               default_fps: float = 30.0) -> tuple[np.ndarray, float]:
    """Decode a video file into memory (:class:`VideoClip` iterated once, the frames stacked).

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

    Memory grows with the clip (about 0.7 MB a 640 × 360 frame): long videos are better streamed through
    :class:`VideoClip`. Implements no paper equation (input side of the paper's real-video experiment, §5).
    """
    clip = VideoClip(path, max_frames, max_height=max_height, default_fps=default_fps)
    return np.stack(list(clip)), clip.fps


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


def iter_masks(path: str | Path, *, threshold: int = 0) -> Iterator[np.ndarray]:
    """The masks of :func:`load_masks`, one ``[H, W]`` bool mask at a time (a PNG folder is read lazily).

    The path is checked when this is called (missing, no PNG, not an ``.npz``); a PNG that cannot be read or has
    another size than the first raises :class:`VideoError` when it is reached. An ``.npz`` is read whole.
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
        return _iter_mask_files(files, threshold)
    return iter(_load_npz_masks(path))


def _iter_mask_files(files: list[Path], threshold: int) -> Iterator[np.ndarray]:
    first: tuple[int, ...] | None = None
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise VideoError(f"mask '{f}' cannot be read as an image")
        m = _mask_from_image(img, threshold)
        if first is not None and m.shape != first:
            raise VideoError(f"mask '{f}' is {m.shape[1]}x{m.shape[0]} (WxH) but '{files[0].name}' is "
                             f"{first[1]}x{first[0]}: all masks must have one size")
        first = m.shape
        yield m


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
    if path.is_dir():
        return np.stack(list(iter_masks(path, threshold=threshold)))
    _check_param("threshold", threshold, kind=int, low=0)
    if not path.exists():
        raise VideoError(f"masks '{path}' do not exist")
    return _load_npz_masks(path)


def _load_npz_masks(path: Path) -> np.ndarray:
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
