"""Person masks from video frames: a learned segmenter (MediaPipe's models on ONNX Runtime) or background subtraction.

On real footage the silhouette front end decides the result. Background subtraction (:mod:`torchsil.runtime.video`)
needs a static camera and a background that shows in most frames; the learned backend segments each frame on its
own, so it works with a moving camera and a person who stands still. Three backends share one interface,
:class:`Segmenter` (``segment(frames [T, H, W, 3] uint8 BGR) -> masks [T, H, W] bool``):

``learned`` (:class:`LearnedSegmenter`, the default where its model files are installed)
    Two MediaPipe models (Apache-2.0, converted once from the mediapipe 0.10.14 wheel's .tflite files to ONNX,
    see ``torchsil/runtime/models/README.md``), run frame by frame, no state between frames:

    1. **Find the person**: the *selfie segmenter* (landscape, input 144 × 256) on the whole frame. The frame is
       resized (area interpolation, aspect kept) to fit 256 × 144 and letterboxed with zeros, converted to RGB
       float in [0, 1]; the output probability is cropped back to the letterbox's content.
       :func:`torchsil.runtime.video.largest_person_component` of ``probability > 0.5``, at that resolution,
       gives the person's box, scaled to the frame; no box → an empty mask.
    2. **Segment the person**: the *pose landmarker*'s segmentation head (``pose_landmark_full``, input 256 × 256)
       on a square crop centred on the box, of side ``roi_scale`` × the box's longer side (MediaPipe frames its
       pose ROI with a 1.25 margin too), upright (no rotation: the crop is not rotated by a body axis as
       MediaPipe's detector would; fine for people who stand or walk), zero outside the frame, bilinear, RGB float
       in [0, 1]. The model's presence score must reach ``min_presence`` (if it does not, stage 1 may have boxed
       part of the person: one retry in a crop ``retry_scale`` times wider, then around that mask's box); its
       segmentation logits go through a
       sigmoid, are warped back to the frame (bilinear; 0 outside the crop) and thresholded at ``threshold``.
    3. **Clean up** as :mod:`torchsil.runtime.video` does: :func:`largest_person_component` keeps the largest
       person-sized component (area in ``[min_area, max_area]`` of the frame) with its overlapping fragments and
       fills small holes. The aspect test is wide (``aspect``), since the model already said it is a person.

``median`` and ``mog2`` (:class:`BackgroundSegmenter`)
    :func:`torchsil.runtime.video.extract_silhouettes` with ``method="median"`` / ``"mog2"``: static camera only,
    they need the whole clip (a per-pixel temporal median, or a MOG2 learning pass) before the first mask.

The matrices of the warps follow OpenCV's convention (pixel centres at integer coordinates), so that crop and
inverse warp meet exactly. This module uses numpy, OpenCV and onnxruntime only and never imports torch.

Example:
    >>> import numpy as np
    >>> from torchsil.runtime.segment import make_segmenter, segment_frames
    >>> frames = np.zeros((2, 36, 64, 3), np.uint8)           # an empty scene
    >>> segment_frames(frames, make_segmenter("median")).shape
    (2, 36, 64)
"""
from __future__ import annotations

import abc
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import cv2
import numpy as np

from torchsil.runtime import video as _video
from torchsil.runtime.checks import check_array as _check_array
from torchsil.runtime.checks import check_param as _check_param

__all__ = [
    "SEGMENTERS",
    "MODELS_DIR",
    "SegmenterError",
    "Segmenter",
    "LearnedSegmenter",
    "BackgroundSegmenter",
    "FrameSegmentation",
    "learned_available",
    "default_segmenter",
    "make_segmenter",
    "segment_frames",
]

SEGMENTERS = ("learned", "median", "mog2")
MODELS_DIR = Path(__file__).resolve().parent / "models"
SELFIE_MODEL = "selfie_landscape.onnx"  # [1, 144, 256, 3] RGB [0, 1] → [1, 144, 256, 1] probability
POSE_MODEL = "pose_landmark_full.onnx"  # [1, 256, 256, 3] RGB [0, 1] → presence [1, 1], logits [1, 256, 256, 1]
_SELFIE_HW = (144, 256)
_POSE_SIDE = 256
_POSE_PRESENCE, _POSE_SEGMENTATION = "Identity_1", "Identity_2"


class SegmenterError(ValueError):
    """A segmenter cannot be built: unknown name, or its model files are missing or unreadable."""


def learned_available(models_dir: str | Path | None = None) -> bool:
    """Whether both ONNX files of the learned backend are present (in ``models_dir``, default the package's)."""
    folder = MODELS_DIR if models_dir is None else Path(models_dir)
    return (folder / SELFIE_MODEL).is_file() and (folder / POSE_MODEL).is_file()


def default_segmenter() -> str:
    """``"learned"`` where its model files are installed, ``"median"`` otherwise."""
    return "learned" if learned_available() else "median"


def _check_frames(frames: Any) -> dict[str, int]:
    return _check_array(frames, "frames", ["T", "H", "W", 3], (np.uint8,))


class Segmenter(abc.ABC):
    """Person masks of a clip: ``segment(frames [T, H, W, 3] uint8 BGR) -> [T, H, W] bool``, one per frame.

    Frames without a person get an all-False mask; no frame is dropped. ``name`` is the backend's name.
    """

    name: str = ""
    per_frame: bool = False  # True: each mask depends on its own frame only (works with a moving camera)

    @abc.abstractmethod
    def segment(self, frames: np.ndarray, *, progress: bool = False) -> np.ndarray:
        """Masks of ``frames``; see the class docstring."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


# --------------------------------------------------------------------------------------------------------------
# background subtraction: the functions of torchsil.runtime.video behind the Segmenter interface
# --------------------------------------------------------------------------------------------------------------

class BackgroundSegmenter(Segmenter):
    """:func:`torchsil.runtime.video.extract_silhouettes` (static camera) as a :class:`Segmenter`.

    Args:
        method: ``"median"`` or ``"mog2"``.
        **options: keyword arguments of :func:`~torchsil.runtime.video.extract_silhouettes` (``threshold``,
            ``edge_band``, ``min_area``, ...), checked there on the first call.
    """

    per_frame = False

    def __init__(self, method: str = "median", **options: Any) -> None:
        _check_param("method", method, choices=("median", "mog2"))
        for bad in ("frames", "method", "progress"):
            if bad in options:
                raise TypeError(f"The '{bad}' option of BackgroundSegmenter is not a constructor option")
        self.name = method
        self.options = dict(options)

    def segment(self, frames: np.ndarray, *, progress: bool = False) -> np.ndarray:
        _check_frames(frames)
        _check_param("progress", progress, kind=bool)
        return _video.extract_silhouettes(frames, method=self.name, progress=progress, **self.options).masks


# --------------------------------------------------------------------------------------------------------------
# learned: MediaPipe selfie segmenter (where) + pose landmarker segmentation (what), on ONNX Runtime
# --------------------------------------------------------------------------------------------------------------

@dataclass
class FrameSegmentation:
    """The learned segmenter's result for one frame.

    Attributes:
        mask: ``[H, W]`` bool person mask (all False when no person).
        probability: ``[H, W]`` float32 person probability of the pose model (zeros when no person was found).
        box: ``[x0, y0, x1, y1]`` int64 (ends exclusive) of the person found by the first stage, or ``None``.
        presence: the pose model's presence score in [0, 1] (0 when stage 1 found nobody).
    """

    mask: np.ndarray
    probability: np.ndarray
    box: np.ndarray | None
    presence: float


def _letterbox(frame: np.ndarray, out_hw: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """Resize (area, aspect kept) into ``out_hw`` and pad with zeros; returns the image and its content rows/cols."""
    H, W = frame.shape[:2]
    oh, ow = out_hw
    s = min(oh / H, ow / W)
    nh, nw = max(1, min(oh, int(round(H * s)))), max(1, min(ow, int(round(W * s))))
    small = cv2.resize(frame, (nw, nh), interpolation=cv2.INTER_AREA)
    top, left = (oh - nh) // 2, (ow - nw) // 2
    out = np.zeros((oh, ow, 3), np.uint8)
    out[top:top + nh, left:left + nw] = small
    return out, (top, top + nh, left, left + nw)


def _to_input(bgr: np.ndarray) -> np.ndarray:
    """uint8 BGR ``[h, w, 3]`` → float32 RGB in [0, 1] ``[1, h, w, 3]`` (the models' input)."""
    return (bgr[None, :, :, ::-1].astype(np.float32) * np.float32(1.0 / 255.0))


def roi_transform(box: np.ndarray, scale: float, side: int) -> np.ndarray:
    """Affine matrix (OpenCV pixel-centre convention) from the frame to the ``side × side`` square crop.

    The crop is centred on the box's centre and spans ``scale`` × the box's longer side, upright.

    Shape:
        box ``[4]`` (``x0, y0, x1, y1``, ends exclusive) → ``[2, 3]`` float64.
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)  # continuous coordinates (pixel edges at integers)
    s = side / (scale * max(x1 - x0, y1 - y0))
    # continuous u' = s (u - cx) + side / 2; OpenCV indexes pixel centres at integers: x = u - 0.5
    tx = 0.5 * side - s * cx + 0.5 * s - 0.5
    ty = 0.5 * side - s * cy + 0.5 * s - 0.5
    return np.array([[s, 0.0, tx], [0.0, s, ty]], dtype=np.float64)


class LearnedSegmenter(Segmenter):
    """Per-frame person segmentation with MediaPipe's selfie segmenter and pose landmarker on ONNX Runtime.

    See the module docstring for the exact pre- and post-processing.

    Args:
        threshold: person where the pose model's probability exceeds this. ``0.5`` is the neutral choice; the
            model's masks run about a pixel wide of the true outline at 360p (see docs/segment.md: 0.8 fits the
            green-screen clip's truth better).
        roi_scale: crop side / the person box's longer side (MediaPipe's pose ROI margin is 1.25).
        min_presence: the pose model's presence score below which the frame has no person.
        coarse_threshold: probability threshold of the first (selfie) stage.
        retry_scale: when the presence score is too low, look once more in a crop this many times wider and, if
            a person is there, segment again around its box (``1``: no retry).
        min_area, max_area, aspect, fill_holes, max_hole: see
            :func:`torchsil.runtime.video.largest_person_component`.
        threads: ONNX Runtime intra-op threads (1: one core per segmenter).
        models_dir: folder holding ``selfie_landscape.onnx`` and ``pose_landmark_full.onnx`` (default: the
            package's ``torchsil/runtime/models``).

    Raises:
        SegmenterError: a model file is missing or cannot be loaded (the message names it).

    Example:
        >>> import numpy as np
        >>> seg = LearnedSegmenter()                              # doctest: +SKIP
        >>> seg.segment(np.zeros((1, 360, 640, 3), np.uint8)).any()  # doctest: +SKIP
        False
    """

    per_frame = True

    def __init__(self, *, threshold: float = 0.5, roi_scale: float = 1.25, min_presence: float = 0.5,
                 coarse_threshold: float = 0.5, retry_scale: float = 2.0, min_area: float = 0.002,
                 max_area: float = 0.9, aspect: tuple[float, float] = (0.2, 20.0), fill_holes: bool = True,
                 max_hole: float = 0.03, threads: int = 1, models_dir: str | Path | None = None) -> None:
        _check_param("threshold", threshold, low=0.0, high=1.0, low_open=True, high_open=True)
        _check_param("roi_scale", roi_scale, low=1.0, high=4.0)
        _check_param("min_presence", min_presence, low=0.0, high=1.0)
        _check_param("coarse_threshold", coarse_threshold, low=0.0, high=1.0, low_open=True, high_open=True)
        _check_param("retry_scale", retry_scale, low=1.0, high=4.0)
        _check_param("threads", threads, kind=int, low=1)
        self.component_args = dict(min_area=min_area, max_area=max_area, aspect=aspect, fill_holes=fill_holes,
                                   max_hole=max_hole)
        _video.largest_person_component(np.zeros((2, 2), dtype=bool), **self.component_args)  # checks them
        self.name = "learned"
        self.threshold, self.roi_scale, self.min_presence = float(threshold), float(roi_scale), float(min_presence)
        self.coarse_threshold, self.threads = float(coarse_threshold), int(threads)
        self.retry_scale = float(retry_scale)
        self.models_dir = MODELS_DIR if models_dir is None else Path(models_dir)
        self._selfie = self._session(SELFIE_MODEL)
        self._pose = self._session(POSE_MODEL)

    def _session(self, filename: str) -> Any:
        import onnxruntime as ort

        path = self.models_dir / filename
        if not path.is_file():
            raise SegmenterError(f"the learned segmenter's model '{path}' is missing (it ships inside the torchsil "
                                 f"package: reinstall, or choose the 'median' or 'mog2' segmenter)")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self.threads
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        if self.threads > 1:  # idle worker threads sleep instead of spinning: on a busy machine spinning costs
            opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as err:  # protobuf / ORT load errors: one message naming the file
            raise SegmenterError(f"the learned segmenter's model '{path}' cannot be loaded: {err}") from err

    def __repr__(self) -> str:
        return (f"LearnedSegmenter(threshold={self.threshold}, roi_scale={self.roi_scale}, "
                f"min_presence={self.min_presence}, threads={self.threads})")

    def _coarse(self, frame: np.ndarray) -> tuple[np.ndarray, tuple[int, int, int, int]]:
        boxed, content = _letterbox(frame, _SELFIE_HW)
        p = self._selfie.run(None, {self._selfie.get_inputs()[0].name: _to_input(boxed)})[0][0, :, :, 0]
        r0, r1, c0, c1 = content
        return np.ascontiguousarray(p[r0:r1, c0:c1]), content

    def coarse_probability(self, frame: np.ndarray) -> np.ndarray:
        """Stage 1: the selfie segmenter's person probability over the whole frame (resized to the frame).

        Shape:
            frame ``[H, W, 3]`` uint8 BGR → ``[H, W]`` float32.
        """
        dims = _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
        p, _ = self._coarse(frame)
        return cv2.resize(p, (dims["W"], dims["H"]), interpolation=cv2.INTER_LINEAR)

    def coarse_box(self, frame: np.ndarray) -> np.ndarray | None:
        """Stage 1's person box in frame pixels (``[x0, y0, x1, y1]``, ends exclusive), or ``None``.

        The largest person-sized component of ``probability > coarse_threshold`` is taken at the model's
        resolution (the content of the 256 × 144 letterbox) and its box scaled to the frame, outward.
        """
        dims = _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
        p, (r0, r1, c0, c1) = self._coarse(frame)
        args = {**self.component_args, "fill_holes": False}
        _, box = _video.largest_person_component(p > self.coarse_threshold, **args)
        if box is None:
            return None
        sx, sy = dims["W"] / (c1 - c0), dims["H"] / (r1 - r0)
        x0, y0, x1, y1 = (float(v) for v in box)
        return np.array([np.floor(x0 * sx), np.floor(y0 * sy), min(dims["W"], np.ceil(x1 * sx)),
                         min(dims["H"], np.ceil(y1 * sy))], dtype=np.int64)

    def roi_probability(self, frame: np.ndarray, box: np.ndarray, scale: float | None = None
                        ) -> tuple[np.ndarray, float]:
        """Stage 2: the pose model's person probability in the crop around ``box``, warped back to the frame.

        Args:
            frame: uint8 BGR ``[H, W, 3]``.
            box: ``[x0, y0, x1, y1]`` (ends exclusive) of the person.
            scale: crop side / the box's longer side (default ``roi_scale``).

        Returns:
            ``(probability [H, W] float32, presence score)``; the probability is 0 outside the crop.
        """
        dims = _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
        box = np.asarray(box)
        _check_array(box, "box", [4])
        M = roi_transform(box, self.roi_scale if scale is None else float(scale), _POSE_SIDE)
        crop = cv2.warpAffine(frame, M, (_POSE_SIDE, _POSE_SIDE), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        presence, logits = self._pose.run([_POSE_PRESENCE, _POSE_SEGMENTATION],
                                          {self._pose.get_inputs()[0].name: _to_input(crop)})
        prob = (1.0 / (1.0 + np.exp(-np.clip(logits[0, :, :, 0], -60.0, 60.0)))).astype(np.float32)
        back = cv2.warpAffine(prob, M, (dims["W"], dims["H"]), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        return back, float(np.ravel(presence)[0])

    def segment_frame(self, frame: np.ndarray) -> FrameSegmentation:
        """Both stages and the clean-up on one frame (see the module docstring).

        Shape:
            frame ``[H, W, 3]`` uint8 BGR → mask ``[H, W]`` bool.
        """
        dims = _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
        empty = np.zeros((dims["H"], dims["W"]), dtype=bool)
        box = self.coarse_box(frame)
        if box is None:
            return FrameSegmentation(empty, np.zeros(empty.shape, np.float32), None, 0.0)
        prob, presence = self.roi_probability(frame, box)
        if presence < self.min_presence and self.retry_scale > 1.0:
            # stage 1 may box a part of the person (torso lost against a like-coloured background): look again
            # in a crop retry_scale times wider, then crop that mask's box at the normal scale
            wide, wide_presence = self.roi_probability(frame, box, self.roi_scale * self.retry_scale)
            if wide_presence >= self.min_presence:
                _, wide_box = _video.largest_person_component(wide > self.threshold, **self.component_args)
                if wide_box is not None:
                    box = wide_box
                    prob, presence = self.roi_probability(frame, box)
        if presence < self.min_presence:
            return FrameSegmentation(empty, prob, box, presence)
        mask = person_in_window(prob > self.threshold, **self.component_args)
        return FrameSegmentation(mask, prob, box, presence)

    def segment(self, frames: np.ndarray, *, progress: bool = False) -> np.ndarray:
        dims = _check_frames(frames)
        _check_param("progress", progress, kind=bool)
        masks = np.zeros((dims["T"], dims["H"], dims["W"]), dtype=bool)
        for t in _progress(range(dims["T"]), progress, "segment"):
            masks[t] = self.segment_frame(frames[t]).mask
        return masks


def person_in_window(mask: np.ndarray, *, min_area: float = 0.002, max_area: float = 0.6, **options: Any
                     ) -> np.ndarray:
    """:func:`torchsil.runtime.video.largest_person_component`'s mask, computed inside the mask's bounding box.

    The learned backend's probability is zero outside its crop, so the connected-component passes need only
    the box of the foreground, padded by one pixel (so that the background around the person stays one region
    and hole filling sees the same holes). The area limits, fractions of the whole frame, are rescaled to the
    window; the result equals the full-frame call (a test compares them).

    Shape:
        ``[H, W]`` bool → ``[H, W]`` bool.
    """
    H, W = mask.shape
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    out = np.zeros_like(mask)
    if rows.size == 0:
        return out
    y0, y1 = max(0, rows[0] - 1), min(H, rows[-1] + 2)
    x0, x1 = max(0, cols[0] - 1), min(W, cols[-1] + 2)
    ratio = (H * W) / ((y1 - y0) * (x1 - x0))
    lo, hi = min_area * ratio, min(1.0, max_area * ratio)
    if lo > 1.0:
        return out  # the window is smaller than the smallest person
    if lo >= hi:  # every component is too large for max_area: make the range empty as the full call would
        return out
    person, _ = _video.largest_person_component(np.ascontiguousarray(mask[y0:y1, x0:x1]), min_area=lo, max_area=hi,
                                                **options)
    out[y0:y1, x0:x1] = person
    return out


def _progress(it: Iterable, on: bool, desc: str) -> Iterable:
    if not on:
        return it
    from tqdm import tqdm

    return tqdm(it, desc=desc, unit="frame")


# --------------------------------------------------------------------------------------------------------------
# entry points
# --------------------------------------------------------------------------------------------------------------

def make_segmenter(name: str | None = None, **options: Any) -> Segmenter:
    """A segmenter by name.

    Args:
        name: one of :data:`SEGMENTERS` (``"learned"``, ``"median"``, ``"mog2"``); ``None``:
            :func:`default_segmenter` (``"learned"`` where its model files are installed).
        **options: the backend's keyword arguments (:class:`LearnedSegmenter` or :class:`BackgroundSegmenter`).

    Returns:
        the :class:`Segmenter`.

    Raises:
        ValueError: unknown ``name``. SegmenterError: the learned backend's model files are missing.
    """
    if name is None:
        name = default_segmenter()
    _check_param("name", name, choices=SEGMENTERS)
    if name == "learned":
        return LearnedSegmenter(**options)
    return BackgroundSegmenter(name, **options)


def segment_frames(frames: np.ndarray, segmenter: Segmenter | str | None = None, *,
                   progress: bool = False) -> np.ndarray:
    """Person masks of a clip.

    Args:
        frames: the video, uint8 BGR (as :func:`torchsil.runtime.video.read_video` gives).
        segmenter: a :class:`Segmenter`, or a name for :func:`make_segmenter` (``None``: the default).
        progress: tqdm bar over frames (learned backend and background subtraction).

    Returns:
        bool masks, one per frame (all False where no person was found).

    Shape:
        ``[T, H, W, 3]`` → ``[T, H, W]``.

    Example:
        >>> frames = np.zeros((3, 36, 64, 3), np.uint8)
        >>> bool(segment_frames(frames, "mog2").any())
        False
    """
    _check_frames(frames)
    if segmenter is None or isinstance(segmenter, str):
        segmenter = make_segmenter(segmenter)
    elif not isinstance(segmenter, Segmenter):
        raise TypeError(f"The 'segmenter' parameter must be a Segmenter or one of {list(SEGMENTERS)}, "
                        f"got {segmenter!r} instead")
    return segmenter.segment(frames, progress=progress)
