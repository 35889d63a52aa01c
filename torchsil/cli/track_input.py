"""``torchsil track``'s input stage: a video, a folder of frames or masks in, the framed silhouettes out, streamed.

:func:`load_input` reads the input frame by frame (:class:`torchsil.runtime.video.VideoClip`, a
:class:`torchsil.cli.segment.FrameFolder`, or :func:`torchsil.runtime.video.iter_masks`), runs the person segmenter
over it (:meth:`torchsil.runtime.segment.Segmenter.stream_masks`) and frames each silhouette with the model's
training framing as it comes, in chunks of :data:`CHUNK` frames. It keeps only what the tracker and the outputs
need (:class:`TrackInput`): the framed silhouettes ``[T, S, S]``, the framing transforms, ``found`` and, per frame,
whether the mask covers the whole frame (the lost-run check). No frame is kept: peak memory does not grow with
the clip beyond those per-frame results (about 16 kB a frame at S = 128).

The overlay needs the full-frame masks and frames again. The masks are kept, only when asked (``keep_masks``), as
:class:`PackedMasks`: each mask's bounding box, bit-packed (``np.packbits``), a few kB a frame instead of the
230 kB of a 640 × 360 bool mask. Re-segmenting instead would cost a second run of the segmenter (the learned one is
the slowest stage of a run) and, for ``mog2``, would need the model in the state it had; packing is exact and
cheap. The frames are decoded again in the overlay's own pass (:attr:`TrackInput.clip`).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from torchsil.cli._common import CLIError, FPS_BOUNDS
from torchsil.cli.segment import FrameFolder, SegmentCLIError, list_frames, scan_frames
from torchsil.runtime import quality as Q
from torchsil.runtime import segment as S
from torchsil.runtime import video as V
from torchsil.runtime.checks import check_param
from torchsil.runtime.framing import Framing

__all__ = ["CHUNK", "PackedMasks", "TrackInput", "check_frames_folder", "frames_again", "load_input", "read_frames"]

CHUNK = 32  # frames framed at a time: 32 full-frame 640 × 360 masks are 7 MB


class PackedMasks:
    """Full-frame bool masks kept small: per frame the mask's bounding box and its pixels, bit-packed.

    ``append(mask)`` adds a frame; ``masks[t]`` gives it back ``[H, W]`` bool, bit for bit; ``len``, ``shape``
    and ``nbytes`` (the stored bytes) as for an array. An empty mask costs nothing but its box.

    >>> pm = PackedMasks((4, 6))
    >>> m = np.zeros((4, 6), bool); m[1:3, 2:5] = True
    >>> pm.append(m); pm.append(np.zeros((4, 6), bool))
    >>> bool((pm[0] == m).all()), bool(pm[1].any()), pm.shape
    (True, False, (2, 4, 6))
    """

    def __init__(self, frame_shape: tuple[int, int]) -> None:
        self.frame_shape = (int(frame_shape[0]), int(frame_shape[1]))
        self._boxes: list[tuple[int, int, int, int]] = []
        self._bits: list[bytes] = []

    def append(self, mask: np.ndarray) -> None:
        if mask.shape != self.frame_shape or mask.dtype != np.bool_:
            raise ValueError(f"The 'mask' parameter must be bool {list(self.frame_shape)}, got {mask.dtype} "
                             f"{list(mask.shape)} instead")
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        if rows.size == 0:
            self._boxes.append((0, 0, 0, 0))
            self._bits.append(b"")
            return
        y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        self._boxes.append((y0, y1, x0, x1))
        self._bits.append(np.packbits(mask[y0:y1, x0:x1]).tobytes())

    def __len__(self) -> int:
        return len(self._boxes)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (len(self), *self.frame_shape)

    @property
    def nbytes(self) -> int:
        return sum(len(b) for b in self._bits) + 16 * len(self._boxes)

    def __getitem__(self, t: int) -> np.ndarray:
        y0, y1, x0, x1 = self._boxes[t]
        out = np.zeros(self.frame_shape, dtype=bool)
        if y1 > y0:
            n = (y1 - y0) * (x1 - x0)
            bits = np.unpackbits(np.frombuffer(self._bits[t], np.uint8), count=n)
            out[y0:y1, x0:x1] = bits.reshape(y1 - y0, x1 - x0).astype(bool)
        return out

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[t] for t in range(len(self)))


@dataclass
class TrackInput:
    """What the tracker is fed, frame by frame (T = number of input frames); no frame of the clip is held.

    Attributes:
        norm: ``[T, S, S]`` bool silhouettes framed as the training renders are (all False where not found).
        transforms: ``[T, 2, 3]`` float64 framing similarity per frame (full frame → framed; NaN where not found).
        found: ``[T]`` bool, a person was found.
        full_frame: ``[T]`` bool, the mask covers the whole frame
            (:func:`torchsil.runtime.quality.full_frame_masks`; the lost-run check).
        fps: frame rate used for the BVH frame time.
        source: the input path, for messages.
        frame_size: ``(H, W)`` of the full frames (after ``max_height``).
        segmenter: the segmenter's name (``None`` for mask input).
        masks: the full-frame masks as :class:`PackedMasks` when ``keep_masks`` was asked (the overlay), else
            ``None``.
        clip: the frames again, for the overlay's second pass (a re-iterable clip that decodes afresh:
            :class:`~torchsil.runtime.video.VideoClip` or :class:`~torchsil.cli.segment.FrameFolder`); ``None``
            for mask input.
    """

    norm: np.ndarray
    transforms: np.ndarray
    found: np.ndarray
    full_frame: np.ndarray
    fps: float
    source: Path
    frame_size: tuple[int, int]
    segmenter: str | None = None
    masks: PackedMasks | None = None
    clip: Any | None = None

    def __len__(self) -> int:
        return int(self.found.shape[0])

    @property
    def nbytes(self) -> int:
        """The bytes the input stage holds (its arrays and packed masks)."""
        arrays = (self.norm, self.transforms, self.found, self.full_frame)
        return sum(a.nbytes for a in arrays) + (self.masks.nbytes if self.masks is not None else 0)


def read_frames(folder: Path, max_frames: int | None = None, *, max_height: int | None = 480) -> np.ndarray:
    """The images of a folder as one clip in memory, in the order and with the rules of ``torchsil segment --frames``
    (:class:`torchsil.cli.segment.FrameFolder` read once and stacked: short clips and tests).

    Raises:
        CLIError: no image, an unreadable image, or images of different sizes (naming the first odd one).
    """
    try:
        files = list_frames(folder)[:max_frames]
        scan_frames(files)
        return np.stack(list(FrameFolder(files, max_height=max_height, one_size=_ONE_SIZE)))
    except SegmentCLIError as err:
        raise CLIError(str(err)) from None


_ONE_SIZE = "tracking needs frames of one size"


def load_input(video: Path | None, masks: Path | None, *, framing: Framing, frames: Path | None = None,
               fps: float | None = None, max_frames: int | None = None, max_height: int | None = 480,
               segmenter: str | None = None, background: str | None = None, keep_masks: bool = False,
               progress: bool = False) -> TrackInput:
    """Read the input, find the person in every frame and frame each silhouette, streaming (module docstring).

    Args:
        video: a video file (exactly one of ``video``, ``masks``, ``frames``).
        masks: a folder of mask PNGs or an ``.npz`` (see :func:`torchsil.runtime.video.load_masks`).
        framing: the model's training framing (:class:`torchsil.runtime.framing.Framing`).
        frames: a folder of images (natural name order, one size; each checked up front: :func:`scan_frames`).
        fps: frame rate override (default: the video's, 30 for masks and frames).
        max_frames: keep only the first frames.
        max_height: downscale taller videos and images to this height first (``None``: full size).
        segmenter: ``"learned"``, ``"median"`` or ``"mog2"`` (:func:`torchsil.runtime.segment.make_segmenter`);
            ``None``: ``background`` if given, else :func:`torchsil.runtime.segment.default_segmenter`.
        background: deprecated alias of ``segmenter`` (``"median"`` or ``"mog2"``).
        keep_masks: keep the full-frame masks (:class:`PackedMasks`) for the overlay.
        progress: tqdm bar over frames.

    Returns:
        a :class:`TrackInput` with one entry per input frame; ``norm`` and ``transforms`` equal
        ``framing.normalise`` / ``framing.transforms`` of the whole clip's masks, bit for bit.

    Raises:
        torchsil.runtime.video.VideoError: unreadable or empty input. torchsil.runtime.segment.SegmenterError:
        the learned segmenter's model files are missing. CLIError: a ``--frames`` image is unreadable or of
        another size.
    """
    if sum(v is not None for v in (video, masks, frames)) != 1:
        raise ValueError("exactly one of 'video', 'masks' and 'frames' must be given")
    if fps is not None:
        check_param("fps", fps, kind=(int, float), low=FPS_BOUNDS[0], high=FPS_BOUNDS[1])
    if masks is not None:
        stream: Iterable[np.ndarray] = V.iter_masks(masks)
        if max_frames is not None:
            stream = (m for _, m in zip(range(max_frames), stream))
        return _frame_stream(stream, framing, keep_masks, fps=float(fps or 30.0), source=Path(masks))
    if background is not None and segmenter is not None and background != segmenter:
        raise ValueError(f"'background' ({background!r}) is a deprecated alias of 'segmenter' ({segmenter!r}): "
                         f"give one of them")
    name = segmenter or background or S.default_segmenter()
    try:
        if video is not None:
            clip: Any = V.VideoClip(video, max_frames, max_height=max_height)
            clip_fps, source = clip.fps, Path(video)
        else:
            files = list_frames(Path(frames))[:max_frames]
            scan_frames(files)
            clip, clip_fps, source = FrameFolder(files, max_height=max_height, one_size=_ONE_SIZE), 30.0, Path(frames)
        seg = S.make_segmenter(name)
        return _frame_stream(seg.stream_masks(clip, progress=progress), framing, keep_masks,
                             fps=float(fps or clip_fps), source=source, segmenter=name, clip=clip)
    except SegmentCLIError as err:
        raise CLIError(str(err)) from None


def _frame_stream(masks: Iterable[np.ndarray], framing: Framing, keep_masks: bool, **fields: Any) -> TrackInput:
    """Frame the masks :data:`CHUNK` at a time; keep the per-frame results (and the packed masks if asked)."""
    norm, transforms, found, full = [], [], [], []
    packed: PackedMasks | None = None
    shape: tuple[int, int] | None = None
    chunk: list[np.ndarray] = []

    def flush() -> None:
        m = np.stack(chunk)
        f = m.reshape(m.shape[0], -1).any(axis=1)
        norm.append(framing.normalise(m, f))
        transforms.append(framing.transforms(m, f))
        found.append(f)
        full.append(Q.full_frame_masks(m))
        chunk.clear()

    for m in masks:
        if shape is None:
            shape = (int(m.shape[0]), int(m.shape[1]))
            packed = PackedMasks(shape) if keep_masks else None
        chunk.append(m)
        if packed is not None:
            packed.append(m)
        if len(chunk) == CHUNK:
            flush()
    if chunk:
        flush()
    if shape is None:
        raise V.VideoError(f"'{fields['source']}' holds no frame")
    return TrackInput(np.concatenate(norm), np.concatenate(transforms), np.concatenate(found), np.concatenate(full),
                      frame_size=shape, masks=packed, **fields)


def frames_again(inp: TrackInput) -> Iterator[np.ndarray | None]:
    """The frames of the input once more, decoded afresh (``None`` per frame for mask input), for the overlay."""
    if inp.clip is None:
        return (None for _ in range(len(inp)))
    return iter(inp.clip)



def check_frames_folder(folder: Path, max_frames: int | None = None) -> None:
    """The images of ``--frames`` (the first ``max_frames``) exist and each opens as an image
    (:func:`torchsil.cli.segment.scan_frames`, microseconds a file), before any expensive stage.

    Raises:
        CLIError: no image, or the first file that is not one (named).
    """
    try:
        scan_frames(list_frames(Path(folder))[:max_frames])
    except SegmentCLIError as err:
        raise CLIError(str(err)) from None
