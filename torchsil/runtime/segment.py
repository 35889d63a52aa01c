"""Person masks from video frames: a learned segmenter (MediaPipe's models on ONNX Runtime) or background subtraction.

On real footage the silhouette front end decides the result. Background subtraction (:mod:`torchsil.runtime.background`)
needs a static camera and a background that shows in most frames; the learned backend needs no background model (it
follows the person from frame to frame through the pose model's landmarks), so it works with a moving camera and a
person who stands still. Three backends share one interface,
:class:`Segmenter` (``segment(frames [T, H, W, 3] uint8 BGR) -> masks [T, H, W] bool``):

``learned`` (:class:`LearnedSegmenter`, the default where its model files are installed)
    Two MediaPipe models (Apache-2.0, converted once from the mediapipe 0.10.14 wheel's .tflite files to ONNX,
    see ``torchsil/runtime/models/README.md``), as MediaPipe's own pose pipeline runs them on video:

    1. **Find the person** (first frame, and after a frame without a person): the *selfie segmenter*
       (landscape, input 144 × 256) on the whole frame. The frame is resized (area interpolation, aspect kept)
       to fit 256 × 144 and letterboxed with zeros, converted to RGB float in [0, 1]; the output probability is
       cropped back to the letterbox's content. The person-sized components of ``probability > 0.5``, at that
       resolution (:func:`torchsil.runtime.background.largest_person_component`'s person first, then the others by
       area, at most ``candidates``), give candidate boxes, scaled to the frame; if none holds a person (stage
       2), those of ``probability > coarse_low`` (0.2) are tried too, then (``zoom``) those of the selfie
       model run at twice the resolution on 3 × 3 overlapping half-size tiles (a small, distant person); none →
       an empty mask.
    2. **Segment the person**: the *pose landmarker* (``pose_landmark_full``, input 256 × 256) on a square crop
       centred on the box, of side ``roi_scale`` × the box's longer side (MediaPipe frames its pose ROI with a
       1.25 margin too), upright (MediaPipe also rotates the crop by the body axis; fine for people who stand or
       walk), zero outside the frame, bilinear, RGB float in [0, 1]. Its presence score must reach
       ``min_presence``, else the next candidate box is tried (and, for each, one retry in a crop ``retry_scale``
       times wider, in case stage 1 boxed only part of the person). Its segmentation logits go through a sigmoid
       and are warped back to the frame (bilinear; 0 outside the crop). With ``reframe``, the pose model then
       runs once more on the ROI of the landmarks it found (:func:`landmark_roi`), the crop of step 3.
    3. **Follow the person** (``track``, in :meth:`LearnedSegmenter.segment` / :meth:`~LearnedSegmenter.stream`):
       the next frame's crop is the ROI of this frame's landmarks (:func:`landmark_roi`: centred on the hips,
       enclosing the whole body, as MediaPipe's video mode does), so stage 1 is skipped; if the pose model finds
       no person there, stage 1 runs on that frame. The ROI comes from the body's landmarks, not from the mask,
       so a limb missing from one mask does not shrink the next crop, and background clutter that stage 1
       merges with the person does not widen it.
    4. **Refine the outline** (``refine``): a :func:`guided_filter` of the probability, guided by the frame's
       grey levels (radius ``refine_radius`` pixels of the model's 256 × 256 output, ``eps = refine_eps``),
       moves the 0.5 contour onto the image's edges where the image has them (the model's output is coarser
       than the frame when the person is large), and is a plain box smoothing where it has none.
    5. **Threshold and clean up** at ``threshold``, as :mod:`torchsil.runtime.background` does:
       :func:`largest_person_component` keeps the largest person-sized component (area in
       ``[min_area, max_area]`` of the frame) with its overlapping fragments and fills small holes. The aspect
       test is wide (``aspect``), since the model already said it is a person.

``median`` and ``mog2`` (:class:`BackgroundSegmenter`)
    :func:`torchsil.runtime.background.extract_silhouettes` with ``method="median"`` / ``"mog2"``: static camera only,
    they need the whole clip (a per-pixel temporal median, or a MOG2 learning pass) before the first mask; their
    :meth:`~Segmenter.stream_masks` reads a re-iterable clip twice (the background, then the masks) and holds one
    frame at a time.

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
import inspect
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

import cv2
import numpy as np

from torchsil.runtime import background as _background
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
_POSE_LANDMARKS, _POSE_PRESENCE, _POSE_SEGMENTATION = "Identity", "Identity_1", "Identity_2"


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


def _clip_length(clip: Any) -> int:
    """The number of frames of a re-iterable clip: its ``len``, else ``count()`` (a
    :class:`~torchsil.runtime.video.VideoClip` steps over the frames undecoded), else one pass."""
    if isinstance(clip, np.ndarray):
        return int(clip.shape[0])
    if hasattr(clip, "__len__"):
        return len(clip)
    if callable(getattr(clip, "count", None)):
        return int(clip.count())
    return sum(1 for _ in clip)


def _clip_sample(clip: Any, indices: np.ndarray) -> np.ndarray:
    """The frames at increasing ``indices`` of a re-iterable clip, stacked ``[n, H, W, 3]`` (``sample()`` where the
    clip has one: a :class:`~torchsil.runtime.video.VideoClip` decodes only those)."""
    if isinstance(clip, np.ndarray):
        return clip[indices]
    if callable(getattr(clip, "sample", None)):
        return np.asarray(clip.sample([int(i) for i in indices]))
    if isinstance(clip, (list, tuple)):
        return np.stack([clip[int(i)] for i in indices])
    want = set(int(i) for i in indices)
    return np.stack([f for t, f in enumerate(clip) if t in want])


class Segmenter(abc.ABC):
    """Person masks of a clip: ``segment(frames [T, H, W, 3] uint8 BGR) -> [T, H, W] bool``, one per frame.

    Frames without a person get an all-False mask; no frame is dropped. ``name`` is the backend's name.
    :meth:`stream_masks` gives the same masks one at a time from a clip that is never held whole.
    """

    name: str = ""
    per_frame: bool = False  # True: needs no background model, frames may come one at a time (moving camera ok)

    @abc.abstractmethod
    def segment(self, frames: np.ndarray, *, progress: bool = False) -> np.ndarray:
        """Masks of ``frames``; see the class docstring."""

    @abc.abstractmethod
    def stream_masks(self, clip: Iterable[np.ndarray], *, progress: bool = False) -> Iterator[np.ndarray]:
        """The masks of :meth:`segment`, bit for bit, one ``[H, W]`` bool mask per frame, lazily.

        Args:
            clip: the frames, uint8 BGR ``[H, W, 3]`` each, in order. ``per_frame`` backends take any iterable
                (one pass); background subtraction needs a *re-iterable* clip (an array, a list, or a
                :class:`~torchsil.runtime.video.VideoClip`, which decodes afresh on each pass), since its
                background comes first: ``median`` counts the frames and reads the sampled ones
                (``VideoClip.count`` / ``sample`` step over the others undecoded), ``mog2`` learns over every
                frame; then a second pass labels the frames.
            progress: a tqdm bar over the labelled frames.

        Memory: one frame at a time, plus the background model (``median``: its sampled frames while the median
        is taken).
        """

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


# --------------------------------------------------------------------------------------------------------------
# background subtraction: the functions of torchsil.runtime.background behind the Segmenter interface
# --------------------------------------------------------------------------------------------------------------

class BackgroundSegmenter(Segmenter):
    """:func:`torchsil.runtime.background.extract_silhouettes` (static camera) as a :class:`Segmenter`.

    Args:
        method: ``"median"`` or ``"mog2"``.
        **options: keyword arguments of :func:`~torchsil.runtime.background.extract_silhouettes` (``threshold``,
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
        return _background.extract_silhouettes(frames, method=self.name, progress=progress, **self.options).masks

    def stream_masks(self, clip: Iterable[np.ndarray], *, progress: bool = False) -> Iterator[np.ndarray]:
        """The masks of :func:`~torchsil.runtime.background.extract_silhouettes`, in two passes over ``clip``
        (see :meth:`Segmenter.stream_masks`): the background first, then each frame's mask in turn.

        The per-frame steps are ``extract_silhouettes``' own
        (:func:`~torchsil.runtime.background.person_from_foreground`); ``tests/cli/test_streaming.py`` holds the two
        equal.
        The median background is bit-identical too: it is the median of the same sampled frames, which the
        first pass picks by index once it has counted the clip.
        """
        _check_param("progress", progress, kind=bool)
        if iter(clip) is clip:  # type: ignore[call-overload]
            raise TypeError(f"The 'clip' parameter of the '{self.name}' segmenter must be re-iterable (an array, a "
                            f"list or a VideoClip: the background is learned in a first pass), got "
                            f"{type(clip).__name__} instead")
        _background.extract_silhouettes(np.zeros((1, 8, 8, 3), np.uint8), method=self.name,
                                        **self.options)  # every option checked as the whole-clip path checks it
        return self._stream(clip, progress)

    def _stream(self, clip: Iterable[np.ndarray], progress: bool) -> Iterator[np.ndarray]:
        o = {**_EXTRACT_DEFAULTS, **self.options}
        fg_args = {k: o[k] for k in ("threshold", "noise_factor", "shadow_ratio", "shadow_chroma",
                                     "highlight_ratio")}
        component_args = {k: o[k] for k in ("min_area", "max_area", "aspect", "fill_holes", "max_hole")}
        mog = None
        if self.name == "median":
            bg = o["background"] if o["background"] is not None else self._median_background(clip, o["bg_samples"])
        else:
            mog = cv2.createBackgroundSubtractorMOG2(history=o["mog2_history"], detectShadows=True)
            T, shape = 0, None
            for frame in clip:  # learning pass
                shape = _check_clip_frame(frame, shape, T, self.name)
                mog.apply(frame)
                T += 1
            if T == 0:
                raise ValueError("The 'clip' parameter must hold at least one frame, got none")
            bg = mog.getBackgroundImage()
            if bg is None or bg.shape != shape:
                bg = self._median_background(clip, o["bg_samples"], T)
        H, W = bg.shape[:2]
        diag = float(np.hypot(H, W))
        k_open = _background._odd_kernel(o["open_frac"] * diag) if o["open_frac"] > 0 else None
        k_close = _background._odd_kernel(o["close_frac"] * diag) if o["close_frac"] > 0 else None
        for t, frame in enumerate(_progress(clip, progress, "silhouettes")):
            _check_clip_frame(frame, bg.shape, t, self.name)
            if mog is None:
                fg = _background.foreground_mask(frame, bg, **fg_args)
            else:
                fg = mog.apply(frame, learningRate=0.0) == 255  # 127 = MOG2's shadow label, 0 = background
            yield _background.person_from_foreground(fg, frame, bg, k_open=k_open, k_close=k_close,
                                                     component_args=component_args, edge_band=o["edge_band"])[0]

    @staticmethod
    def _median_background(clip: Iterable[np.ndarray], samples: int, T: int | None = None) -> np.ndarray:
        """:func:`~torchsil.runtime.background.estimate_background` of the clip, from its sampled frames only."""
        T = _clip_length(clip) if T is None else T
        if T == 0:
            raise ValueError("The 'clip' parameter must hold at least one frame, got none")
        idx = np.unique(np.round(np.linspace(0, T - 1, min(samples, T))).astype(np.int64))  # as estimate_background
        sampled = _clip_sample(clip, idx)
        _check_array(sampled, "clip", ["S", "H", "W", 3], (np.uint8,))
        return _background.estimate_background(sampled, samples=int(idx.size))  # the same frames: the same median


_EXTRACT_DEFAULTS = {k: v.default for k, v in inspect.signature(_background.extract_silhouettes).parameters.items()
                     if v.default is not inspect.Parameter.empty}


def _check_clip_frame(frame: Any, shape: tuple[int, ...] | None, t: int, name: str) -> tuple[int, ...]:
    """Frame ``t`` of a streamed clip is uint8 BGR ``[H, W, 3]`` of the first frame's size; returns its shape."""
    _check_array(frame, f"clip[{t}]", ["H", "W", 3], (np.uint8,))
    if shape is not None and frame.shape != tuple(shape):
        raise ValueError(f"The 'clip' parameter must hold frames of one size for the '{name}' segmenter: frame {t} "
                         f"is {frame.shape[1]}x{frame.shape[0]}, frame 0 {shape[1]}x{shape[0]}")
    return frame.shape


# --------------------------------------------------------------------------------------------------------------
# learned: MediaPipe selfie segmenter (where) + pose landmarker segmentation (what), on ONNX Runtime
# --------------------------------------------------------------------------------------------------------------

@dataclass
class FrameSegmentation:
    """The learned segmenter's result for one frame.

    Attributes:
        mask: ``[H, W]`` bool person mask (all False when no person).
        probability: ``[H, W]`` float32 person probability: the pose model's, refined by the guided filter when
            ``refine`` (zeros when no person was found; 0 outside the crop).
        box: ``[x0, y0, x1, y1]`` (ends exclusive, float64) of the region the last crop was framed on (a
            person box of stage 1, or a landmark ROI), or ``None`` when stage 1 found nobody.
        presence: the pose model's presence score in [0, 1] (0 when stage 1 found nobody).
        next_roi: the ROI for the next frame, from this frame's landmarks (:func:`landmark_roi`), or ``None`` when
            there is no person.
        detected: whether stage 1 (the selfie segmenter) ran on this frame (False: the crop followed ``roi``).
        landmarks: ``[33, 2]`` float64 the pose model's body landmarks (MediaPipe Pose's 33, in its order) in frame
            pixels (continuous: pixel edges at integers), or ``None`` when no crop was run; read them where
            ``presence`` is high (``benchmarks/real_video.py`` scores tracks against them).
    """

    mask: np.ndarray
    probability: np.ndarray
    box: np.ndarray | None
    presence: float
    next_roi: np.ndarray | None = None
    detected: bool = True
    landmarks: np.ndarray | None = None


@dataclass
class _PoseResult:
    prob: np.ndarray         # [h, w] float32 probability inside the window (0 outside the crop)
    window: tuple[int, int, int, int]  # (y0, y1, x0, x1) of the frame covered by the crop
    presence: float
    landmarks: np.ndarray    # [39, 2] float64 landmark positions in frame pixels (continuous: edges at integers)
    side: float              # the crop's side in frame pixels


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


def crop_window(M: np.ndarray, side: int, H: int, W: int) -> tuple[int, int, int, int]:
    """The frame rows and columns ``(y0, y1, x0, x1)`` (ends exclusive) that a square crop covers.

    ``M`` is an upright crop matrix of :func:`roi_transform` (frame → ``side × side`` crop). The crop's footprint
    (continuous coordinates), widened by the reach of bilinear sampling (one crop pixel) and one pixel more,
    clipped to the frame; ``(0, 1, 0, 1)`` when the crop misses
    the frame altogether.
    """
    s = float(M[0, 0])
    u0, v0 = (-0.5 - M[0, 2]) / s + 0.5, (-0.5 - M[1, 2]) / s + 0.5
    extent = side / s
    pad = int(np.ceil(1.0 / s)) + 1  # bilinear sampling reaches one crop pixel (1 / s frame pixels) beyond it
    x0, y0 = max(0, int(np.floor(u0)) - pad), max(0, int(np.floor(v0)) - pad)
    x1, y1 = min(W, int(np.ceil(u0 + extent)) + pad), min(H, int(np.ceil(v0 + extent)) + pad)
    if x1 <= x0 or y1 <= y0:
        return 0, 1, 0, 1
    return y0, y1, x0, x1


def warp_to_window(crop_values: np.ndarray, M: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
    """Warp a crop's values back to the frame (bilinear, 0 outside the crop), only inside ``window``.

    Equals ``cv2.warpAffine(crop_values, M, (W, H), WARP_INVERSE_MAP)[y0:y1, x0:x1]`` (the full-frame warp; a
    test compares them) at the cost of the window.

    Shape:
        ``[side, side]`` float32 → ``[y1 − y0, x1 − x0]`` float32.
    """
    y0, y1, x0, x1 = window
    Mw = np.array(M, dtype=np.float64)
    Mw[:, 2] += Mw[:, :2] @ np.array([x0, y0], dtype=np.float64)  # window pixel (i, j) = frame pixel (x0+i, y0+j)
    return cv2.warpAffine(crop_values, Mw, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)


def landmark_roi(landmarks: np.ndarray) -> np.ndarray | None:
    """MediaPipe's tracking ROI from the pose landmarks: a square centred on the hips, side 2 × hips-to-head-top.

    The pose model's landmarks 33 and 34 are its auxiliary "alignment" points: the centre of the hips and a
    point such that the circle about the hips through it encloses the whole body (MediaPipe's
    ``pose_landmarks_to_roi``: centre landmark 33, size 2 × |34 − 33|, then scaled by 1.25). Returned as the box
    of that circle, so that :func:`roi_transform` with ``scale = roi_scale`` (1.25) frames it as MediaPipe does
    (upright here: MediaPipe also rotates the crop by the body axis).

    Shape:
        landmarks ``[39, 2]`` (frame pixels, continuous) → ``[4]`` float64 ``x0, y0, x1, y1``, or ``None`` when
        the points coincide (no usable ROI).
    """
    c, top = landmarks[33], landmarks[34]
    half = float(np.hypot(*(top - c)))
    if not np.isfinite(half) or half < 1.0:
        return None
    return np.array([c[0] - half, c[1] - half, c[0] + half, c[1] + half], dtype=np.float64)


def _box_sums(x: np.ndarray, r: int) -> np.ndarray:
    """Sums over the ``(2r+1)²`` window about each pixel, clipped to the image (zeros outside)."""
    return cv2.boxFilter(x, -1, (2 * r + 1, 2 * r + 1), normalize=False, borderType=cv2.BORDER_CONSTANT)


def guided_filter(guide: np.ndarray, src: np.ndarray, radius: int, eps: float) -> np.ndarray:
    """He, Sun & Tang's guided filter (ECCV 2010), grey guide: edge-aware smoothing of ``src`` along ``guide``.

    In each ``(2r+1)²`` window ω the output is a linear function of the guide, ``q = a I + b``, with
    ``a = cov_ω(I, p) / (var_ω(I) + eps)`` and ``b = mean_ω(p) − a mean_ω(I)``; each pixel averages the ``(a, b)``
    of the windows that contain it. Windows are clipped to the image (means over the pixels inside), as in the
    paper's reference code. Where the guide has an edge inside the window (variance ≫ ``eps``), ``q`` steps where
    the guide steps; in flat regions it is the box-smoothed ``p``.

    Args:
        guide: ``[h, w]`` float32 guide ``I`` (e.g. grey levels in [0, 1]).
        src: ``[h, w]`` float32 input ``p`` (e.g. a probability).
        radius: window radius ``r`` in pixels (≥ 1).
        eps: regularisation (in the guide's units squared).

    Shape:
        ``[h, w]``, ``[h, w]`` → ``[h, w]`` float32.
    """
    I = np.asarray(guide, dtype=np.float32)
    p = np.asarray(src, dtype=np.float32)
    n = _box_sums(np.ones_like(I), radius)
    mean_I, mean_p = _box_sums(I, radius) / n, _box_sums(p, radius) / n
    cov = _box_sums(I * p, radius) / n - mean_I * mean_p
    var = _box_sums(I * I, radius) / n - mean_I * mean_I
    a = cov / (var + np.float32(eps))
    b = mean_p - a * mean_I
    return (_box_sums(a, radius) / n) * I + _box_sums(b, radius) / n


class LearnedSegmenter(Segmenter):
    """Person segmentation with MediaPipe's selfie segmenter and pose landmarker on ONNX Runtime.

    See the module docstring for the exact pre- and post-processing.

    Args:
        threshold: person where the (refined) probability exceeds this; ``0.5`` is the neutral choice.
        roi_scale: crop side / the person box's longer side (MediaPipe's pose ROI margin is 1.25).
        min_presence: the pose model's presence score below which the frame has no person.
        coarse_threshold: probability threshold of the first (selfie) stage.
        coarse_low: the lower threshold of stage 1 tried when no box of ``coarse_threshold`` holds a person
            (at most ``coarse_threshold``; equal: no second try).
        retry_scale: when the presence score is too low, look once more in a crop this many times wider and, if
            a person is there, segment again around its box (``1``: no retry).
        candidates: how many of stage 1's person-sized components (largest first) are tried until one has a
            person (a patch of background that stage 1 took for a person, or merged into it, is passed over).
        zoom: when stage 1 finds nobody in the whole frame, look again at twice the resolution
            (:meth:`zoomed_probability`, 9 more runs of the selfie model; a small, distant person).
        reframe: when stage 1 found the person, segment once more in the ROI of the landmarks found (the crop
            MediaPipe's model is trained on: stage 1's box may miss the feet or include clutter).
        track: in :meth:`segment`, frame each crop on the previous frame's landmark ROI (:func:`landmark_roi`,
            MediaPipe's video mode) and run stage 1 only on the first frame and after a frame without a person.
            ``False``: every frame is segmented on its own.
        refine: refine the probability with a :func:`guided_filter` guided by the frame's grey levels before the
            threshold (moves the outline onto the image's edges).
        refine_radius: the guided filter's radius in the pose model's output pixels (converted to frame pixels
            with the crop's scale, at least 1).
        refine_eps: the guided filter's ``eps`` (grey levels in [0, 1]).
        min_area, max_area, aspect, fill_holes, max_hole: see
            :func:`torchsil.runtime.background.largest_person_component`.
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
                 coarse_threshold: float = 0.5, coarse_low: float = 0.2, retry_scale: float = 2.0,
                 candidates: int = 3, zoom: bool = True, reframe: bool = True, track: bool = True,
                 refine: bool = True,
                 refine_radius: float = 3.0,
                 refine_eps: float = 1e-3,
                 min_area: float = 0.002, max_area: float = 0.9, aspect: tuple[float, float] = (0.2, 20.0),
                 fill_holes: bool = True, max_hole: float = 0.03, threads: int = 1,
                 models_dir: str | Path | None = None) -> None:
        _check_param("threshold", threshold, low=0.0, high=1.0, low_open=True, high_open=True)
        _check_param("roi_scale", roi_scale, low=1.0, high=4.0)
        _check_param("min_presence", min_presence, low=0.0, high=1.0)
        _check_param("coarse_threshold", coarse_threshold, low=0.0, high=1.0, low_open=True, high_open=True)
        _check_param("coarse_low", coarse_low, low=0.0, high=float(coarse_threshold), low_open=True)
        _check_param("retry_scale", retry_scale, low=1.0, high=4.0)
        _check_param("candidates", candidates, kind=int, low=1)
        _check_param("zoom", zoom, kind=bool)
        _check_param("reframe", reframe, kind=bool)
        _check_param("track", track, kind=bool)
        _check_param("refine", refine, kind=bool)
        _check_param("refine_radius", refine_radius, low=0.0, low_open=True)
        _check_param("refine_eps", refine_eps, low=0.0, low_open=True)
        _check_param("threads", threads, kind=int, low=1)
        self.component_args = dict(min_area=min_area, max_area=max_area, aspect=aspect, fill_holes=fill_holes,
                                   max_hole=max_hole)
        _background.largest_person_component(np.zeros((2, 2), dtype=bool), **self.component_args)  # checks them
        self.name = "learned"
        self.threshold, self.roi_scale, self.min_presence = float(threshold), float(roi_scale), float(min_presence)
        self.coarse_threshold, self.coarse_low = float(coarse_threshold), float(coarse_low)
        self.threads = int(threads)
        self.retry_scale, self.candidates, self.track = float(retry_scale), int(candidates), bool(track)
        self.reframe, self.zoom = bool(reframe), bool(zoom)
        self.refine, self.refine_radius, self.refine_eps = bool(refine), float(refine_radius), float(refine_eps)
        self.models_dir = MODELS_DIR if models_dir is None else Path(models_dir)
        self._selfie = self._session(SELFIE_MODEL)
        self._pose = self._session(POSE_MODEL)
        self._selfie_input = self._selfie.get_inputs()[0].name
        self._pose_input = self._pose.get_inputs()[0].name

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
                f"min_presence={self.min_presence}, track={self.track}, refine={self.refine}, "
                f"threads={self.threads})")

    # ---------------------------------------------------------------------------------------- stage 1
    def _coarse(self, frame: np.ndarray) -> tuple[np.ndarray, tuple[int, int, int, int]]:
        boxed, content = _letterbox(frame, _SELFIE_HW)
        p = self._selfie.run(None, {self._selfie_input: _to_input(boxed)})[0][0, :, :, 0]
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

    def zoomed_probability(self, frame: np.ndarray) -> np.ndarray:
        """Stage 1 at twice the resolution: the selfie segmenter on 3 × 3 overlapping half-size tiles.

        Tiles of half the frame's height and width, at offsets 0, ¼ and ½ of each, each letterboxed into the
        model's 256 × 144 input like the whole frame; their probabilities are pasted (maximum where tiles
        overlap) into a mosaic twice the size of the whole frame's content at the model's resolution. A person
        too small for the whole-frame pass (about a tenth of the frame's height in the model's input) is four
        times larger in a tile.

        Shape:
            frame ``[H, W, 3]`` uint8 BGR → ``[2h, 2w]`` float32 (``h × w``: the frame's letterbox content).
        """
        dims = _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
        H, W = dims["H"], dims["W"]
        r0, r1, c0, c1 = self._content(H, W)
        mh, mw = 2 * (r1 - r0), 2 * (c1 - c0)
        mosaic = np.zeros((mh, mw), np.float32)
        th, tw = max(1, H // 2), max(1, W // 2)
        for y0 in sorted({0, (H - th) // 2, H - th}):
            for x0 in sorted({0, (W - tw) // 2, W - tw}):
                p, _ = self._coarse(np.ascontiguousarray(frame[y0:y0 + th, x0:x0 + tw]))
                ys, ye = int(round(y0 * mh / H)), int(round((y0 + th) * mh / H))
                xs, xe = int(round(x0 * mw / W)), int(round((x0 + tw) * mw / W))
                tile = cv2.resize(p, (xe - xs, ye - ys), interpolation=cv2.INTER_LINEAR)
                np.maximum(mosaic[ys:ye, xs:xe], tile, out=mosaic[ys:ye, xs:xe])
        return mosaic

    @staticmethod
    def _content(H: int, W: int) -> tuple[int, int, int, int]:
        """The rows and columns of the selfie input that a ``H × W`` frame's letterbox fills."""
        oh, ow = _SELFIE_HW
        s = min(oh / H, ow / W)
        nh, nw = max(1, min(oh, int(round(H * s)))), max(1, min(ow, int(round(W * s))))
        top, left = (oh - nh) // 2, (ow - nw) // 2
        return top, top + nh, left, left + nw

    def coarse_boxes(self, frame: np.ndarray, threshold: float | None = None) -> list[np.ndarray]:
        """Stage 1's candidate person boxes in frame pixels (``[x0, y0, x1, y1]``, ends exclusive), best first.

        At the model's resolution (the content of the 256 × 144 letterbox), the components of
        ``probability > threshold`` (default ``coarse_threshold``): first
        :func:`~torchsil.runtime.background.largest_person_component`'s person (the largest person-sized component with
        its fragments), then the other person-sized components by decreasing area, at most ``candidates`` boxes,
        each scaled to the frame outward. Empty: nobody.
        """
        dims = _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
        p, content = self._coarse(frame)
        t = self.coarse_threshold if threshold is None else float(threshold)
        return self._candidates(p, content, dims["H"], dims["W"], t)

    def _candidates(self, p: np.ndarray, content: tuple[int, int, int, int], H: int, W: int, threshold: float
                    ) -> list[np.ndarray]:
        r0, r1, c0, c1 = content
        fg = p > threshold
        args = {**self.component_args, "fill_holes": False}
        person, box = _background.largest_person_component(fg, **args)
        if box is None:
            return []
        boxes = [box]
        if self.candidates > 1:
            n, _, stats, _ = cv2.connectedComponentsWithStats((fg & ~person).astype(np.uint8), connectivity=8)
            h, w = fg.shape
            lo, hi = args["min_area"] * h * w, args["max_area"] * h * w
            a_lo, a_hi = args["aspect"]
            for k in 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable"):
                x, y, bw, bh, area = (int(v) for v in stats[k])
                if lo <= area <= hi and a_lo <= bh / bw <= a_hi:
                    boxes.append(np.array([x, y, x + bw, y + bh], dtype=np.int64))
                if len(boxes) >= self.candidates:
                    break
        sx, sy = W / (c1 - c0), H / (r1 - r0)
        return [np.array([np.floor(b[0] * sx), np.floor(b[1] * sy), min(W, np.ceil(b[2] * sx)),
                          min(H, np.ceil(b[3] * sy))], dtype=np.int64) for b in boxes]

    def coarse_box(self, frame: np.ndarray) -> np.ndarray | None:
        """Stage 1's best person box (the first of :meth:`coarse_boxes`), or ``None``."""
        boxes = self.coarse_boxes(frame)
        return boxes[0] if boxes else None

    # ---------------------------------------------------------------------------------------- stage 2
    def _pose_crop(self, frame: np.ndarray, box: np.ndarray, scale: float) -> _PoseResult:
        """The pose model on the crop around ``box``; probability warped back into the crop's frame window."""
        H, W = frame.shape[:2]
        M = roi_transform(box, scale, _POSE_SIDE)
        crop = cv2.warpAffine(frame, M, (_POSE_SIDE, _POSE_SIDE), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        landmarks, presence, logits = self._pose.run([_POSE_LANDMARKS, _POSE_PRESENCE, _POSE_SEGMENTATION],
                                                     {self._pose_input: _to_input(crop)})
        prob = (1.0 / (1.0 + np.exp(-np.clip(logits[0, :, :, 0], -60.0, 60.0)))).astype(np.float32)
        y0, y1, x0, x1 = crop_window(M, _POSE_SIDE, H, W)
        back = warp_to_window(prob, M, (y0, y1, x0, x1))
        s = M[0, 0]
        # landmarks: crop pixels (continuous, 0..256) → frame pixels (continuous)
        pts = landmarks.reshape(-1, 5)[:, :2].astype(np.float64)
        frame_pts = (pts - 0.5 - M[:, 2]) / s + 0.5
        return _PoseResult(back, (y0, y1, x0, x1), float(np.ravel(presence)[0]), frame_pts, _POSE_SIDE / s)

    def _full(self, r: _PoseResult, shape: tuple[int, int]) -> np.ndarray:
        out = np.zeros(shape, np.float32)
        y0, y1, x0, x1 = r.window
        out[y0:y1, x0:x1] = r.prob
        return out

    def roi_probability(self, frame: np.ndarray, box: np.ndarray, scale: float | None = None
                        ) -> tuple[np.ndarray, float]:
        """Stage 2: the pose model's person probability in the crop around ``box``, warped back to the frame.

        Args:
            frame: uint8 BGR ``[H, W, 3]``.
            box: ``[x0, y0, x1, y1]`` (ends exclusive) of the person.
            scale: crop side / the box's longer side (default ``roi_scale``).

        Returns:
            ``(probability [H, W] float32, presence score)``; the probability is 0 outside the crop (not refined).
        """
        dims = _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
        box = np.asarray(box)
        _check_array(box, "box", [4])
        r = self._pose_crop(frame, box, self.roi_scale if scale is None else float(scale))
        return self._full(r, (dims["H"], dims["W"])), r.presence

    def refine_probability(self, frame: np.ndarray, prob: np.ndarray, side: float) -> np.ndarray:
        """The guided-filter refinement of a probability map (``refine``), in the box of ``prob > 0.02``.

        Args:
            frame: uint8 BGR ``[H, W, 3]`` (its grey levels guide the filter).
            prob: ``[H, W]`` float32 probability.
            side: the crop's side in frame pixels: the radius is ``refine_radius × side / 256`` frame pixels
                (at least 1), i.e. ``refine_radius`` pixels of the pose model's output.

        Returns:
            ``[H, W]`` float32, equal to ``prob`` outside the padded box.
        """
        H, W = prob.shape
        r = max(1, int(round(self.refine_radius * side / _POSE_SIDE)))
        support = prob > 0.02  # where the filter can matter: q stays near 0 where p is near 0
        rows, cols = np.flatnonzero(support.any(axis=1)), np.flatnonzero(support.any(axis=0))
        if rows.size == 0:
            return prob
        pad = 2 * r + 1
        y0, y1 = max(0, rows[0] - pad), min(H, rows[-1] + pad + 1)
        x0, x1 = max(0, cols[0] - pad), min(W, cols[-1] + pad + 1)
        grey = cv2.cvtColor(frame[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY).astype(np.float32) * np.float32(1 / 255)
        out = prob.copy()
        out[y0:y1, x0:x1] = guided_filter(grey, prob[y0:y1, x0:x1], r, self.refine_eps)
        return out

    def _finish(self, frame: np.ndarray, r: _PoseResult, box: np.ndarray, detected: bool) -> FrameSegmentation:
        H, W = frame.shape[:2]
        prob = self._full(r, (H, W))
        if r.presence < self.min_presence:
            return FrameSegmentation(np.zeros((H, W), bool), prob, box, r.presence, None, detected,
                                     r.landmarks[:33].copy())
        if self.refine:
            prob = self.refine_probability(frame, prob, r.side)
        mask = person_in_window(prob > self.threshold, **self.component_args)
        roi = landmark_roi(r.landmarks) if mask.any() else None
        return FrameSegmentation(mask, prob, box, r.presence, roi, detected, r.landmarks[:33].copy())

    def _detect(self, frame: np.ndarray) -> FrameSegmentation:
        """Stage 1, then stage 2 on each candidate box until one holds a person (with the wide retry).

        If no candidate of ``probability > coarse_threshold`` holds a person, the candidates of
        ``probability > coarse_low`` are tried (hysteresis: where the selfie model is unsure of the body and sure
        only of the head, the lower threshold boxes the whole person); then, with ``zoom``, those of
        :meth:`zoomed_probability` (a person too small for the whole-frame pass).
        """
        H, W = frame.shape[:2]
        p, content = self._coarse(frame)
        first: tuple[_PoseResult, np.ndarray] | None = None
        tried: list[np.ndarray] = []
        passes = [(p, content, self.coarse_threshold), (p, content, self.coarse_low)]
        if self.zoom:
            passes.append((None, None, self.coarse_threshold))
        for prob, where, threshold in passes:
            if prob is None:  # nobody at the whole frame's scale: look for a small (distant) person, zoomed in
                prob = self.zoomed_probability(frame)
                where = (0, prob.shape[0], 0, prob.shape[1])
            for box in self._candidates(prob, where, H, W, threshold):
                if any(np.array_equal(box, b) for b in tried):
                    continue
                tried.append(box)
                box = box.astype(np.float64)
                r = self._pose_crop(frame, box, self.roi_scale)
                if r.presence < self.min_presence and self.retry_scale > 1.0:
                    # stage 1 may box a part of the person (torso lost against a like-coloured background): look
                    # again in a crop retry_scale times wider, then crop that mask's box at the normal scale
                    wide = self._pose_crop(frame, box, self.roi_scale * self.retry_scale)
                    if wide.presence >= self.min_presence:
                        _, wide_box = _background.largest_person_component(wide.prob > self.threshold,
                                                                      **self.component_args)
                        if wide_box is not None:
                            y0, _, x0, _ = wide.window
                            box = wide_box.astype(np.float64) + np.array([x0, y0, x0, y0])
                            r = self._pose_crop(frame, box, self.roi_scale)
                if first is None:
                    first = (r, box)
                if r.presence >= self.min_presence:
                    roi = landmark_roi(r.landmarks) if self.reframe else None
                    if roi is not None:  # once more, framed on the body's landmarks as the tracked frames are
                        again = self._pose_crop(frame, roi, self.roi_scale)
                        if again.presence >= self.min_presence:
                            r, box = again, roi
                    return self._finish(frame, r, box, True)
        if first is None:
            return FrameSegmentation(np.zeros((H, W), bool), np.zeros((H, W), np.float32), None, 0.0, None, True)
        return self._finish(frame, first[0], first[1], True)

    def segment_frame(self, frame: np.ndarray, roi: np.ndarray | None = None) -> FrameSegmentation:
        """Segment one frame (see the module docstring).

        Args:
            frame: uint8 BGR ``[H, W, 3]``.
            roi: a crop region from the previous frame (``FrameSegmentation.next_roi``); the pose model runs on
                it directly, and stage 1 runs only when it holds no person. ``None``: stage 1 first.

        Shape:
            frame ``[H, W, 3]`` uint8 BGR → mask ``[H, W]`` bool.
        """
        _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
        if roi is not None:
            roi = np.asarray(roi, dtype=np.float64)
            _check_array(roi, "roi", [4])
            r = self._pose_crop(frame, roi, self.roi_scale)
            if r.presence >= self.min_presence:
                out = self._finish(frame, r, roi, False)
                if out.mask.any():
                    return out
        return self._detect(frame)

    def stream(self, frames: Iterable[np.ndarray]) -> Iterator[FrameSegmentation]:
        """Segment frames in order, following the person from frame to frame when ``track`` (lazy).

        The crop of each frame is the previous frame's landmark ROI; stage 1 runs on the first frame, after a
        frame without a person, and when the frame size changes. Frames may come one at a time (a folder of
        images read lazily).
        """
        roi, shape = None, None
        for frame in frames:
            if frame.shape != shape:
                roi, shape = None, frame.shape
            out = self.segment_frame(frame, roi)
            roi = out.next_roi if self.track else None
            yield out

    def stream_masks(self, clip: Iterable[np.ndarray], *, progress: bool = False) -> Iterator[np.ndarray]:
        """The masks of :meth:`stream` (following the person from frame to frame), one pass over any iterable."""
        _check_param("progress", progress, kind=bool)
        return (out.mask for out in self.stream(_progress(clip, progress, "segment")))

    def segment(self, frames: np.ndarray, *, progress: bool = False) -> np.ndarray:
        dims = _check_frames(frames)
        _check_param("progress", progress, kind=bool)
        masks = np.zeros((dims["T"], dims["H"], dims["W"]), dtype=bool)
        for t, out in enumerate(self.stream(_progress(frames, progress, "segment"))):
            masks[t] = out.mask
        return masks


def person_in_window(mask: np.ndarray, *, min_area: float = 0.002, max_area: float = 0.6, **options: Any
                     ) -> np.ndarray:
    """:func:`torchsil.runtime.background.largest_person_component`'s mask, computed inside the mask's bounding box.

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
    person, _ = _background.largest_person_component(np.ascontiguousarray(mask[y0:y1, x0:x1]), min_area=lo, max_area=hi,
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
