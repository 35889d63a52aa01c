"""Finding the person by background subtraction (the paper's §5: "naive background subtraction").

The paper's last experiment (Agarwal & Triggs 2004, §5, fig. 6) tracks a real video whose silhouettes come from
"naive background subtraction" and so carry shadows and holes. This module is that step:

1. :func:`estimate_background` takes the per-pixel **temporal median** over frames sampled evenly through the
   clip. A walking person covers any given pixel for only part of the clip, so as long as each pixel shows the
   background in more than half of the sampled frames the median *is* the background, with no learning rate,
   no warm-up frames and no dependence on frame order. (OpenCV's MOG2, ``method="mog2"``, is offered for clips
   where the camera's exposure drifts or the person stands still for most of the clip: it adapts over time and
   labels shadows itself, but it needs a warm-up and can absorb a slow walker into the background.)
2. :func:`foreground_mask` marks pixels whose colour is far from the background's, then removes **shadows**: a
   shadow darkens the background but keeps its chromaticity, so a pixel whose brightness is a fraction
   ``shadow_ratio`` of the background's and whose normalised-rgb chromaticity ``(r, g) = (R, G) / (R + G + B)``
   is within ``shadow_chroma`` of the background's is a shadow, not the person (Cucchiara et al.'s test, in
   normalised rgb instead of HSV so that it needs no hue wrap-around).
3. :func:`extract_silhouettes` cleans the mask morphologically and keeps the largest connected person-sized
   component (:func:`largest_person_component`, plus large fragments overlapping it), optionally filling small
   holes and snapping edges (:func:`refine_edges`). Frames without a person are marked in ``found`` and keep an
   all-False mask: they are never dropped, so frame indices stay those of the video.

Frames come from :mod:`torchsil.runtime.video`; the silhouettes go on to :mod:`torchsil.runtime.framing`. This
module uses numpy and OpenCV only and never imports torch. Scalar arguments are checked with
:mod:`torchsil.runtime.checks` (torch-free).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from torchsil.runtime.checks import check_pair
from torchsil.runtime.checks import check_array as _check_array
from torchsil.runtime.checks import check_param as _check_param

__all__ = ["SilhouetteTrack", "estimate_background", "foreground_mask", "largest_person_component", "refine_edges",
           "person_from_foreground", "extract_silhouettes"]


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
    lo, hi = check_pair("shadow_ratio", shadow_ratio, 0.0)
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
    a_lo, a_hi = check_pair("aspect", aspect, 0.0)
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


def person_from_foreground(fg: np.ndarray, frame: np.ndarray, background: np.ndarray, *, k_open: np.ndarray | None,
                           k_close: np.ndarray | None, component_args: dict, edge_band: int
                           ) -> tuple[np.ndarray, np.ndarray | None]:
    """One frame's clean-up of :func:`extract_silhouettes` (shared with the streamed segmenters): the raw foreground
    opened and closed by the kernels, its :func:`largest_person_component`, the edges refined over ``edge_band``
    pixels (:func:`refine_edges`). Returns the person mask ``[H, W]`` and its box (``None``: no person)."""
    fg8 = fg.astype(np.uint8)
    if k_open is not None:
        fg8 = cv2.morphologyEx(fg8, cv2.MORPH_OPEN, k_open)
    if k_close is not None:
        fg8 = cv2.morphologyEx(fg8, cv2.MORPH_CLOSE, k_close)
    person, box = largest_person_component(fg8 > 0, **component_args)
    if box is not None and edge_band > 0:
        person = refine_edges(frame, background, person, band=edge_band)
        box = _box(person)
    return person, box


def extract_silhouettes(frames: np.ndarray, *, method: str = "median", background: np.ndarray | None = None,
                        bg_samples: int = 60, threshold: float = 30.0, noise_factor: float = 4.0,
                        shadow_ratio: tuple[float, float] = (0.3, 0.97), shadow_chroma: float = 0.06,
                        highlight_ratio: float = 2.0, open_frac: float = 0.004, close_frac: float = 0.005,
                        min_area: float = 0.002, max_area: float = 0.6, aspect: tuple[float, float] = (0.7, 8.0),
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
        threshold, noise_factor, shadow_ratio, shadow_chroma, highlight_ratio: see :func:`foreground_mask` (median
            method).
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
        person, box = person_from_foreground(fg, frames[t], bg, k_open=k_open, k_close=k_close,
                                             component_args=component_args, edge_band=edge_band)
        if box is not None:
            masks[t], boxes[t], found[t] = person, box, True
    return SilhouetteTrack(masks=masks, boxes=boxes, found=found, background=bg, method=method)
