"""From a real video (or a folder of masks) to silhouettes framed like the training renders.

The paper's last experiment (Agarwal & Triggs 2004, §5, fig. 6) tracks a real video whose silhouettes come from
"naive background subtraction" and so carry shadows and holes. This module is that front end:

1. :func:`read_video` decodes a file with OpenCV into ``uint8 [T, H, W, 3]`` BGR frames.
2. :func:`estimate_background` takes the per-pixel **temporal median** over frames sampled evenly through the
   clip. A walking person covers any given pixel for only part of the clip, so as long as each pixel shows the
   background in more than half of the sampled frames the median *is* the background, with no learning rate,
   no warm-up frames and no dependence on frame order. (OpenCV's MOG2, ``method="mog2"``, is offered for clips
   where the camera's exposure drifts or the person stands still for most of the clip: it adapts over time and
   labels shadows itself, but it needs a warm-up and can absorb a slow walker into the background.)
3. :func:`foreground_mask` marks pixels whose colour is far from the background's, then removes **shadows**: a
   shadow darkens the background but keeps its chromaticity, so a pixel whose brightness is a fraction
   ``shadow_ratio`` of the background's and whose normalised-rgb chromaticity ``(r, g) = (R, G) / (R + G + B)``
   is within ``shadow_chroma`` of the background's is a shadow, not the person (Cucchiara et al.'s test, in
   normalised rgb instead of HSV so that it needs no hue wrap-around).
4. :func:`extract_silhouettes` cleans the mask morphologically and keeps the largest connected person-sized
   component (plus large fragments overlapping it), optionally filling small holes. Frames without a person
   are marked in ``found`` and keep an all-False mask: they are never dropped, so frame indices stay those of
   the video.
5. :func:`normalise_silhouettes` frames each silhouette as the renderer frames training silhouettes.
6. :func:`load_masks` reads masks somebody else segmented (a folder of PNGs or an ``.npz``).

This module uses numpy and OpenCV only and never imports torch: the torch-free ONNX runtime uses it too. Scalar
arguments are checked with :mod:`torchsil.runtime.checks` (torch-free).
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from torchsil.runtime.checks import check_array as _check_array
from torchsil.runtime.checks import check_param as _check_param

__all__ = [
    "VideoError",
    "SilhouetteTrack",
    "read_video",
    "estimate_background",
    "foreground_mask",
    "largest_person_component",
    "refine_edges",
    "extract_silhouettes",
    "Framing",
    "measure_framing",
    "normalisation_transforms",
    "normalise_silhouettes",
    "load_masks",
]

_PNG_SUFFIXES = (".png",)


class VideoError(ValueError):
    """A video or mask source cannot be used: missing, unreadable, empty or inconsistent. The message names it."""


# --------------------------------------------------------------------------------------------------------------
# argument checks (torchsil.runtime.checks)
# --------------------------------------------------------------------------------------------------------------

def _check_pair(name: str, value: Any, low: float, high: float | None = None, *, ordered: bool = True
                ) -> tuple[float, float]:
    """A pair of numbers in ``[low, high]``; ``ordered``: a range ``(lo, hi)`` with ``lo < hi``."""
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        what = "(lo, hi)" if ordered else "(a, b)"
        raise ValueError(f"The '{name}' parameter must be a pair {what} of numbers, got {value!r} instead")
    lo = float(_check_param(f"{name}[0]", value[0], low=low, high=high))
    hi = float(_check_param(f"{name}[1]", value[1], low=low, high=high))
    if ordered and not lo < hi:
        raise ValueError(f"The '{name}' parameter must have lo < hi, got {value!r} instead")
    return lo, hi


def _as_bool_masks(masks: Any, name: str) -> np.ndarray:
    """``[T, H, W]`` bool/uint8 array (or anything with ``.numpy()``, e.g. a CPU tensor) → bool array."""
    if not isinstance(masks, np.ndarray) and hasattr(masks, "detach"):
        masks = masks.detach().cpu().numpy()
    _check_array(masks, name, ["T", "H", "W"], (np.bool_, np.uint8))
    return masks if masks.dtype == np.bool_ else masks > 0


# --------------------------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------------------------
# background and foreground
# --------------------------------------------------------------------------------------------------------------

def estimate_background(frames: np.ndarray, samples: int = 60) -> np.ndarray:
    """Per-pixel temporal median of frames sampled evenly through the clip.

    Args:
        frames: the video.
        samples: at most this many frames (evenly spaced, first and last included) enter the median.

    Returns:
        the background image, ``uint8`` BGR.

    Shape:
        frames ``[T, H, W, 3]`` → ``[H, W, 3]``.

    Correct wherever the background shows in more than half of the sampled frames, i.e. wherever the person
    stays less than half of the clip; a person standing still for most of the clip is absorbed into it.
    """
    _check_array(frames, "frames", ["T", "H", "W", 3], (np.uint8,))
    _check_param("samples", samples, kind=int, low=1)
    T = frames.shape[0]
    idx = np.unique(np.round(np.linspace(0, T - 1, min(samples, T))).astype(np.int64))
    bg = np.empty(frames.shape[1:], dtype=np.uint8)
    rows = max(1, (1 << 22) // max(1, idx.size * frames.shape[2] * 3))  # bound the float temporary (~32 MB)
    for r0 in range(0, frames.shape[1], rows):
        block = frames[idx, r0:r0 + rows]  # [S, rows, W, 3]
        bg[r0:r0 + rows] = np.round(np.median(block, axis=0)).astype(np.uint8)
    return bg


def foreground_mask(frame: np.ndarray, background: np.ndarray, *, threshold: float = 30.0,
                    noise_factor: float = 4.0, shadow_ratio: tuple[float, float] = (0.3, 0.97),
                    shadow_chroma: float = 0.06, highlight_ratio: float = 2.0) -> np.ndarray:
    """Raw foreground of one frame by colour distance to the background, with shadows removed.

    A pixel is foreground when ``‖I − B‖₂ > τ`` (BGR, 0..255 scale) with
    ``τ = max(threshold, noise_factor · 1.4826 · median_pixels ‖I − B‖₂)``: the median over the frame's pixels is
    a robust estimate of the sensor / compression noise level, since most pixels are background. A foreground pixel
    is then declared a shadow and dropped when

        shadow_ratio[0] ≤ (R+G+B)/(R_B+G_B+B_B) ≤ shadow_ratio[1]   and   |r − r_B| + |g − g_B| ≤ shadow_chroma

    with normalised-rgb chromaticity ``r = R/(R+G+B)``, ``g = G/(R+G+B)`` (a shadow darkens, keeps the hue).
    The same chromaticity test with the brightness ratio in ``(1, highlight_ratio]`` drops the reverse change:
    background that lay in shadow in most sampled frames (the floor under a long trailing shadow), so that the
    median is darker there than the lit floor.

    Args:
        frame: the video frame, ``uint8`` BGR.
        background: the background image, ``uint8`` BGR (e.g. from :func:`estimate_background`).
        threshold: minimum colour distance for foreground.
        noise_factor: multiple of the robust noise level that the threshold must at least be.
        shadow_ratio: brightness ratio range of a shadow w.r.t. the background.
        shadow_chroma: maximum L1 chromaticity change of a shadow.
        highlight_ratio: maximum brightening accepted as an illumination-only change (``1`` disables).

    Returns:
        bool foreground mask (no morphology, no component selection).

    Shape:
        frame ``[H, W, 3]``, background ``[H, W, 3]`` → ``[H, W]``.
    """
    dims = _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
    _check_array(background, "background", [dims["H"], dims["W"], 3], (np.uint8,))
    _check_param("threshold", threshold, low=0.0)
    _check_param("noise_factor", noise_factor, low=0.0)
    lo, hi = _check_pair("shadow_ratio", shadow_ratio, 0.0)
    _check_param("shadow_chroma", shadow_chroma, low=0.0, high=2.0)
    _check_param("highlight_ratio", highlight_ratio, low=1.0)
    f = frame.astype(np.float32)
    b = background.astype(np.float32)
    dist = np.sqrt(((f - b) ** 2).sum(axis=2))  # [H, W]
    tau = max(float(threshold), float(noise_factor) * 1.4826 * float(np.median(dist)))
    fg = dist > tau
    if shadow_chroma > 0.0:
        sf = f.sum(axis=2) + 1e-3  # [H, W]
        sb = b.sum(axis=2) + 1e-3
        ratio = sf / sb
        chroma = np.abs(f[..., 2] / sf - b[..., 2] / sb) + np.abs(f[..., 1] / sf - b[..., 1] / sb)  # r, g
        lit = ((ratio >= lo) & (ratio <= hi)) | ((ratio > 1.0) & (ratio <= highlight_ratio))
        shadow = lit & (chroma <= shadow_chroma)
        fg &= ~shadow
    return fg


def _fill_small_holes(mask: np.ndarray, max_hole: int) -> np.ndarray:
    """Fill background regions enclosed by ``mask`` (not touching the border) of at most ``max_hole`` pixels."""
    inv = (~mask).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    if n <= 1:
        return mask
    H, W = mask.shape
    x, y, w, h, area = (stats[:, i] for i in range(5))
    touches = (x == 0) | (y == 0) | (x + w == W) | (y + h == H)
    fill = (~touches) & (area <= max_hole)
    fill[0] = False  # label 0 is the foreground itself in the inverted image
    return mask | fill[labels]


def _box(mask: np.ndarray) -> np.ndarray | None:
    """``[x0, y0, x1, y1]`` (int64, ends exclusive) of a mask's pixels, ``None`` when empty."""
    ys = np.flatnonzero(mask.any(axis=1))
    if ys.size == 0:
        return None
    xs = np.flatnonzero(mask.any(axis=0))
    return np.array([xs[0], ys[0], xs[-1] + 1, ys[-1] + 1], dtype=np.int64)


def largest_person_component(mask: np.ndarray, *, min_area: float = 0.002, max_area: float = 0.6,
                             aspect: tuple[float, float] = (0.7, 8.0), merge_fraction: float = 0.05,
                             fill_holes: bool = True, max_hole: float = 0.03
                             ) -> tuple[np.ndarray, np.ndarray | None]:
    """Keep the person in a cleaned foreground mask: the largest 8-connected component, if person-sized.

    The largest component must cover ``[min_area, max_area]`` of the frame and have a bounding-box
    height / width in ``aspect``; otherwise there is no person. Other components of at least ``merge_fraction``
    of its area whose boxes overlap its box are merged in (a hand or foot cut off by a thin gap). Holes enclosed
    by the silhouette of at most ``max_hole`` of its area are filled when ``fill_holes`` (segmentation holes
    where clothing matches the background); larger ones (an arm against the body) are kept.

    Args:
        mask: bool foreground.
        min_area, max_area: person area range as fractions of the frame.
        aspect: bounding-box height / width range.
        merge_fraction: fragments at least this fraction of the person's area, touching its box, join it.
        fill_holes: fill small enclosed holes.
        max_hole: largest hole filled, as a fraction of the person's area.

    Returns:
        ``(person, box)``: the bool person mask and its box ``[x0, y0, x1, y1]`` (int64, ends exclusive), or an
        all-False mask and ``None`` when no component qualifies.

    Shape:
        ``[H, W]`` → ``[H, W]``, box ``[4]``.
    """
    _check_array(mask, "mask", ["H", "W"], (np.bool_,))
    _check_param("min_area", min_area, low=0.0, high=1.0)
    _check_param("max_area", max_area, low=0.0, high=1.0, low_open=True)
    if min_area >= max_area:
        raise ValueError(f"The 'min_area' parameter must be below 'max_area' ({max_area}), got {min_area!r} instead")
    a_lo, a_hi = _check_pair("aspect", aspect, 0.0)
    _check_param("merge_fraction", merge_fraction, low=0.0, high=1.0, low_open=True)
    _check_param("fill_holes", fill_holes, kind=bool)
    _check_param("max_hole", max_hole, low=0.0, high=1.0)
    H, W = mask.shape
    empty = np.zeros_like(mask)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return empty, None
    areas = stats[1:, cv2.CC_STAT_AREA]
    best = 1 + int(np.argmax(areas))
    area = int(stats[best, cv2.CC_STAT_AREA])
    if not (min_area * H * W <= area <= max_area * H * W):
        return empty, None
    bx, by, bw, bh = (int(stats[best, i]) for i in range(4))
    keep = np.zeros(n, dtype=bool)
    keep[best] = True
    for k in range(1, n):
        if k == best or stats[k, cv2.CC_STAT_AREA] < merge_fraction * area:
            continue
        x, y, w, h = (int(stats[k, i]) for i in range(4))
        if x < bx + bw and bx < x + w and y < by + bh and by < y + h:
            keep[k] = True
    person = keep[labels]
    box = _box(person)
    assert box is not None  # the component is nonempty
    x0, y0, x1, y1 = (int(v) for v in box)
    if not (a_lo <= (y1 - y0) / (x1 - x0) <= a_hi):
        return empty, None
    if fill_holes and max_hole > 0.0:
        person = _fill_small_holes(person, int(max_hole * person.sum()))
    return person, box


def refine_edges(frame: np.ndarray, background: np.ndarray, mask: np.ndarray, *, band: int = 1,
                 window: int = 9) -> np.ndarray:
    """Move the silhouette's edge to where the colour is half-way between person and background.

    A fixed colour threshold well below the person/background contrast puts the edge where a pixel is only a
    little person, which dilates the silhouette by about a pixel; video codecs make it worse by storing colour
    at half resolution (4:2:0 chroma), so that colour bleeds across edges. Each pixel within ``band`` pixels of
    the mask's edge is re-labelled by the nearer of two colours: the background's at that pixel, and the local
    person colour ``F`` (mean colour of the mask's interior, i.e. the mask eroded by ``band``, in a
    ``window × window`` box). Pixels with no interior pixel in their window keep their label.

    Args:
        frame: the video frame, ``uint8`` BGR.
        background: the background image, ``uint8`` BGR.
        mask: bool person mask of the frame.
        band: half-width of the re-labelled band, pixels (0 returns ``mask`` unchanged).
        window: side of the box over which the local person colour is averaged, pixels (odd).

    Returns:
        the refined bool mask.

    Shape:
        frame ``[H, W, 3]``, background ``[H, W, 3]``, mask ``[H, W]`` → ``[H, W]``.
    """
    dims = _check_array(frame, "frame", ["H", "W", 3], (np.uint8,))
    _check_array(background, "background", [dims["H"], dims["W"], 3], (np.uint8,))
    _check_array(mask, "mask", [dims["H"], dims["W"]], (np.bool_,))
    _check_param("band", band, kind=int, low=0)
    _check_param("window", window, kind=int, low=1)
    if window % 2 == 0:
        raise ValueError(f"The 'window' parameter must be an odd int, got {window!r} instead")
    if band == 0 or not mask.any():
        return mask
    kernel = np.ones((2 * band + 1, 2 * band + 1), np.uint8)
    m8 = mask.astype(np.uint8)
    inner = cv2.erode(m8, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    outer = cv2.dilate(m8, kernel)
    ring = (outer > 0) & (inner == 0)
    f = frame.astype(np.float32)
    w = inner.astype(np.float32)
    count = cv2.boxFilter(w, -1, (window, window), normalize=False, borderType=cv2.BORDER_CONSTANT)
    local = cv2.boxFilter(f * w[..., None], -1, (window, window), normalize=False,
                          borderType=cv2.BORDER_CONSTANT)  # [H, W, 3] sums of interior colours
    known = ring & (count > 0.5)
    F = local[known] / count[known][:, None]  # [n, 3] local person colour
    I = f[known]
    B = background.astype(np.float32)[known]
    out = mask.copy()
    out[known] = ((I - F) ** 2).sum(axis=1) < ((I - B) ** 2).sum(axis=1)
    return out


@dataclass
class SilhouetteTrack:
    """Silhouettes extracted from a video, one entry per frame (frames without a person are kept and marked).

    Attributes:
        masks: ``[T, H, W]`` bool person masks in full-frame pixels (all False where not found).
        boxes: ``[T, 4]`` int64 ``[x0, y0, x1, y1]`` boxes, ends exclusive (zeros where not found).
        found: ``[T]`` bool, a person-sized silhouette was found in the frame.
        background: ``[H, W, 3]`` uint8 BGR background estimate.
        method: ``"median"`` or ``"mog2"``.
    """

    masks: np.ndarray
    boxes: np.ndarray
    found: np.ndarray
    background: np.ndarray
    method: str

    def __len__(self) -> int:
        return int(self.masks.shape[0])


def _odd_kernel(size_px: float) -> np.ndarray:
    k = max(1, int(round(size_px)) | 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def extract_silhouettes(frames: np.ndarray, *, method: str = "median", background: np.ndarray | None = None,
                        bg_samples: int = 60, threshold: float = 30.0, noise_factor: float = 4.0,
                        shadow_ratio: tuple[float, float] = (0.3, 0.97), shadow_chroma: float = 0.06,
                        highlight_ratio: float = 2.0, open_frac: float = 0.004, close_frac: float = 0.005, min_area: float = 0.002,
                        max_area: float = 0.6, aspect: tuple[float, float] = (0.7, 8.0),
                        fill_holes: bool = True, max_hole: float = 0.03, edge_band: int = 1,
                        mog2_history: int = 200, progress: bool = False) -> SilhouetteTrack:
    """Person silhouettes of a static-camera video by background subtraction (the paper's §5 front end).

    Per frame: raw foreground (:func:`foreground_mask` against the median background, or MOG2 with its own
    shadow label), a morphological opening (removes speckle) and closing (bridges thin gaps) with elliptical
    kernels whose diameters are ``open_frac`` / ``close_frac`` of the frame diagonal, then
    :func:`largest_person_component`, and finally :func:`refine_edges` against the background image.

    Args:
        frames: the video, ``uint8`` BGR.
        method: ``"median"`` (temporal median background, the default: see the module docstring) or ``"mog2"``
            (OpenCV's adaptive Gaussian mixture, run over the clip twice: once to learn, once to label).
        background: a known background image for ``"median"`` (skips the estimate).
        bg_samples: frames entering the median.
        threshold, noise_factor, shadow_ratio, shadow_chroma, highlight_ratio: see :func:`foreground_mask` (median method).
        open_frac, close_frac: morphology kernel diameters as fractions of the frame diagonal (0 disables).
        min_area, max_area, aspect, fill_holes, max_hole: see :func:`largest_person_component`.
        edge_band: band of :func:`refine_edges` in pixels (0: no edge refinement).
        mog2_history: MOG2 history length in frames.
        progress: show a tqdm progress bar.

    Returns:
        a :class:`SilhouetteTrack` with one mask, box and ``found`` flag per input frame.

    Shape:
        frames ``[T, H, W, 3]`` → masks ``[T, H, W]``, boxes ``[T, 4]``, found ``[T]``.
    """
    dims = _check_array(frames, "frames", ["T", "H", "W", 3], (np.uint8,))
    _check_param("method", method, choices=("median", "mog2"))
    if background is not None:
        if method != "median":
            raise ValueError("The 'background' parameter is only used by method='median', got method='mog2'")
        _check_array(background, "background", [dims["H"], dims["W"], 3], (np.uint8,))
    _check_param("open_frac", open_frac, low=0.0, high=0.2)
    _check_param("close_frac", close_frac, low=0.0, high=0.2)
    _check_param("edge_band", edge_band, kind=int, low=0)
    _check_param("mog2_history", mog2_history, kind=int, low=1)
    _check_param("progress", progress, kind=bool)
    T, H, W = dims["T"], dims["H"], dims["W"]
    diag = float(np.hypot(H, W))
    k_open = _odd_kernel(open_frac * diag) if open_frac > 0 else None
    k_close = _odd_kernel(close_frac * diag) if close_frac > 0 else None
    component_args = dict(min_area=min_area, max_area=max_area, aspect=aspect, fill_holes=fill_holes,
                          max_hole=max_hole)
    # validate the per-frame settings once, before any expensive work
    largest_person_component(np.zeros((2, 2), dtype=bool), **component_args)
    if method == "median":
        bg = estimate_background(frames, bg_samples) if background is None else background
        fg_args = dict(threshold=threshold, noise_factor=noise_factor, shadow_ratio=shadow_ratio,
                       shadow_chroma=shadow_chroma, highlight_ratio=highlight_ratio)
        foreground_mask(bg[:1, :1], bg[:1, :1], **fg_args)
        mog = None
    else:
        mog = cv2.createBackgroundSubtractorMOG2(history=mog2_history, detectShadows=True)
        for frame in frames:  # learning pass
            mog.apply(frame)
        bg = mog.getBackgroundImage()
        if bg is None or bg.shape != (H, W, 3):
            bg = estimate_background(frames, bg_samples)
    masks = np.zeros((T, H, W), dtype=bool)
    boxes = np.zeros((T, 4), dtype=np.int64)
    found = np.zeros(T, dtype=bool)
    iterator: Any = range(T)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, desc="silhouettes", unit="frame")
    for t in iterator:
        if mog is None:
            fg = foreground_mask(frames[t], bg, **fg_args)
        else:
            fg = mog.apply(frames[t], learningRate=0.0) == 255  # 127 = MOG2's shadow label, 0 = background
        fg8 = fg.astype(np.uint8)
        if k_open is not None:
            fg8 = cv2.morphologyEx(fg8, cv2.MORPH_OPEN, k_open)
        if k_close is not None:
            fg8 = cv2.morphologyEx(fg8, cv2.MORPH_CLOSE, k_close)
        person, box = largest_person_component(fg8 > 0, **component_args)
        if box is not None and edge_band > 0:
            person = refine_edges(frames[t], bg, person, band=edge_band)
            box = _box(person)
        if box is not None:
            masks[t], boxes[t], found[t] = person, box, True
    return SilhouetteTrack(masks=masks, boxes=boxes, found=found, background=bg, method=method)


# --------------------------------------------------------------------------------------------------------------
# framing like the renderer
# --------------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Framing:
    """Where a silhouette sits in a square image, as fractions of the image side.

    Attributes:
        fill: bounding-box height / image height.
        centre_u: centroid column (pixel-centre convention) / image width.
        centre_v: bounding-box centre row / image height.
    """

    fill: float = 0.8
    centre_u: float = 0.5
    centre_v: float = 0.5


def _box_rows_centroid(m: np.ndarray) -> tuple[float, float, float] | None:
    """(top edge, bottom edge, centroid column) of a nonempty mask in continuous pixel coordinates."""
    ys = np.flatnonzero(m.any(axis=1))
    if ys.size == 0:
        return None
    cx = float(np.nonzero(m)[1].mean()) + 0.5
    return float(ys[0]), float(ys[-1] + 1), cx


def measure_framing(masks: Any) -> Framing:
    """The median framing of a set of (rendered) silhouettes, for :func:`normalise_silhouettes` to reproduce.

    Args:
        masks: bool/uint8 masks, e.g. training renders; empty masks are ignored.

    Returns:
        the per-frame medians of box height, centroid column and box-centre row, as fractions of the image.

    Shape:
        ``[T, H, W]`` → :class:`Framing`.

    Raises:
        ValueError: every mask is empty.
    """
    masks = _as_bool_masks(masks, "masks")
    H, W = masks.shape[1:]
    stats = [s for s in (_box_rows_centroid(m) for m in masks) if s is not None]
    if not stats:
        raise ValueError("'masks' must hold at least one nonempty silhouette, got only empty ones")
    a = np.array(stats)  # [n, 3]
    return Framing(fill=float(np.median(a[:, 1] - a[:, 0]) / H), centre_u=float(np.median(a[:, 2]) / W),
                   centre_v=float(np.median(0.5 * (a[:, 0] + a[:, 1])) / H))


def _found_array(found: Any, T: int, masks: np.ndarray) -> np.ndarray:
    if found is None:
        return masks.reshape(T, -1).any(axis=1)
    if not isinstance(found, np.ndarray) and hasattr(found, "detach"):
        found = found.detach().cpu().numpy()
    _check_array(found, "found", [T], (np.bool_,))
    return found


def normalisation_transforms(masks: Any, found: Any | None = None, size: int = 128, fill: float = 0.8, *,
                             centre: tuple[float, float] = (0.5, 0.5)) -> np.ndarray:
    """The per-frame similarity :func:`normalise_silhouettes` applies: full-frame → normalised pixel coordinates.

    In continuous pixel coordinates (pixel centres at ``i + 0.5``), ``u' = s·u + t_u`` and ``v' = s·v + t_v``
    with ``s = fill · size / box height``, chosen so that the centroid column goes to ``centre[0] · size`` and the
    box-centre row to ``centre[1] · size``. The inverse maps tracked, projected skeletons back onto the video.

    Args:
        masks, found, size, fill, centre: as :func:`normalise_silhouettes`.

    Returns:
        float64 ``[[s, 0, t_u], [0, s, t_v]]`` per frame; NaN where the frame is not found or its mask is empty.

    Shape:
        masks ``[T, H, W]``, found ``[T]`` → ``[T, 2, 3]``.
    """
    masks = _as_bool_masks(masks, "masks")
    T = masks.shape[0]
    found = _found_array(found, T, masks)
    _check_param("size", size, kind=int, low=4)
    _check_param("fill", fill, kind=(int, float), low=0.0, high=1.0, low_open=True)
    cu, cv = _check_pair("centre", centre, 0.0, 1.0, ordered=False)
    out = np.full((T, 2, 3), np.nan)
    for t in range(T):
        box = _box_rows_centroid(masks[t]) if found[t] else None
        if box is None:
            continue
        y0, y1, cx = box  # pixel edges and the centroid column
        s = fill * size / (y1 - y0)
        out[t] = [[s, 0.0, cu * size - s * cx], [0.0, s, cv * size - s * 0.5 * (y0 + y1)]]
    return out


def normalise_silhouettes(masks: Any, found: Any | None = None, size: int = 128, fill: float = 0.8, *,
                          centre: tuple[float, float] = (0.5, 0.5)) -> np.ndarray:
    """Reframe full-frame silhouettes the way the renderer frames training silhouettes.

    Each found silhouette is scaled (same factor in u and v) so that its bounding-box height is ``fill · size``,
    and translated so that its centroid column lies at ``centre[0] · size`` and its bounding-box centre row at
    ``centre[1] · size`` (default: the image centre). The training renders (:mod:`torchsil.render.dataset` with
    :class:`torchsil.render.camera.Camera`) instead scale a body of fixed *standing* stature to ``Camera.fill`` at the
    target's depth and aim the camera at a point that moves with the root, so a pose's silhouette height and
    place vary with the pose. :func:`measure_framing` on training renders gives the ``fill`` and ``centre`` that
    reproduce their median framing (``torchsil track`` measures it on the model's mean pose).
    Residual difference: in the renders a crouching or striding pose is shorter and sits where its root puts
    it; here every silhouette is exactly ``fill`` tall at the median place. The descriptor is translation
    invariant and its radii scale with the silhouette's height, so what has to match is the rasterisation scale
    (pixels per body height), and it does to within the pose's height variation (a few per cent).
    :func:`normalisation_transforms` gives the similarity per frame. Resampling: the mask is low-pass filtered
    before a downscale (Gaussian, σ = 0.5 / s input pixels for a scale s < 1), warped bilinearly and thresholded
    at 0.5, which approximates the renderer's point sampling at pixel centres of the ideal shape.

    Args:
        masks: bool/uint8 full-frame masks (numpy array, or a CPU tensor).
        found: bool per frame; frames not found (or with empty masks) give all-False output. ``None``: every
            frame with a nonempty mask.
        size: output side length in pixels (square, as the renderer's default 128 × 128).
        fill: silhouette height as a fraction of ``size``.
        centre: ``(u, v)`` fractions of ``size`` for the centroid column and the box-centre row.

    Returns:
        bool masks ``[T, size, size]``.

    Shape:
        masks ``[T, H, W]``, found ``[T]`` → ``[T, size, size]``.
    """
    transforms = normalisation_transforms(masks, found, size, fill, centre=centre)  # checks every argument
    masks = _as_bool_masks(masks, "masks")
    out = np.zeros((masks.shape[0], size, size), dtype=bool)
    for t in np.flatnonzero(np.isfinite(transforms[:, 0, 0])):
        s, tu, tv = transforms[t, 0, 0], transforms[t, 0, 2], transforms[t, 1, 2]
        src = masks[t].astype(np.float32)
        if s < 1.0:
            sigma = 0.5 / s
            src = cv2.GaussianBlur(src, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_CONSTANT)
        # OpenCV indexes pixel centres at integers: x_cv = u − 0.5, so x'_cv = s·x_cv + (t_u + 0.5·s − 0.5)
        M = np.array([[s, 0.0, tu + 0.5 * s - 0.5], [0.0, s, tv + 0.5 * s - 0.5]], dtype=np.float64)
        warped = cv2.warpAffine(src, M, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=0.0)
        out[t] = warped >= 0.5
    return out
