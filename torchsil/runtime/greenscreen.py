"""Keying a green-screen clip: the person's coverage of each pixel (a matte), as the truth a segmenter is held to.

The rendered clip in ``../shared/data/video/`` walks over a green screen, so its truth comes from a key. It is
MPEG-4 with 4:2:0 chroma, colour stored at half resolution and smeared further by the codec (across an edge Cr / Cb
take about 8 pixels of the 720p frame to change, the luma 3), so a key on colour alone (:func:`chroma_background`)
puts its edge where the colour flips, 2–4 pixels inside the person's luma edge all round, and calls the
green-tinted edge of the dark clothes and hair background (docs/guides/segmentation.md). :func:`luma_refined_alpha`
keeps the colour key away from its edge and decides the pixels near it from the full-resolution luma;
:func:`person_alpha` gives either key at a working size and :func:`load_keyed_clip` a whole clip with its truth.
:mod:`torchsil.runtime.composite` pastes the keyed person over other backgrounds.

numpy and OpenCV only (torch-free). ``tests/runtime/test_truth.py`` holds :func:`luma_refined_alpha` against a
pixel-by-pixel loop.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from torchsil.runtime.background import largest_person_component
from torchsil.runtime.video import read_video

__all__ = ["KEYS", "SIZE", "chroma_background", "luma_refined_alpha", "person_alpha", "load_keyed_clip",
           "window_stats"]

SIZE = (640, 360)  # (W, H) at which the benchmark and the tests compare masks
KEYS = ("luma", "chroma")


def chroma_background(frame: np.ndarray) -> np.ndarray:
    """Green-screen pixels of a BGR frame: green hue (OpenCV H in [35, 85] of 180), saturated (S ≥ 90), not black.

    The screen's shadow is dark but still saturated green, so it counts as background; the person's dark clothes
    are unsaturated, so they do not. Shape: ``[H, W, 3]`` → ``[H, W]`` bool.
    """
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    return (h >= 35) & (h <= 85) & (s >= 90) & (v >= 20)


def window_stats(values: np.ndarray, mask: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Count, mean and standard deviation of ``values`` over the ``mask`` pixels of each ``(2r+1)²`` window
    (clipped to the image), float64. Shape: ``[h, w]`` twice → three ``[h, w]``."""
    w = (2 * radius + 1, 2 * radius + 1)
    m = mask.astype(np.float64)
    y = values.astype(np.float64)

    def box(x):
        return cv2.boxFilter(x, cv2.CV_64F, w, normalize=False, borderType=cv2.BORDER_CONSTANT)

    n = box(m)
    mean = box(y * m) / np.maximum(n, 1.0)
    var = np.maximum(box(y * y * m) / np.maximum(n, 1.0) - mean * mean, 0.0)
    return n, mean, np.sqrt(var)


def luma_refined_alpha(frame: np.ndarray, band: int = 4, radius: int = 16, min_contrast: float = 20.0,
                       spread: float = 2.0) -> np.ndarray:
    """The person's coverage of each pixel: the colour key, with the pixels near its edge decided by luma.

    1. ``B = chroma_background(frame)``. *Sure background* / *sure person*: the pixels of ``B`` / of ``~B`` whose
       whole ``(2·band+1)²`` square lies in ``B`` / ``~B`` (an erosion; beyond the image does not count). The
       rest, within ``band`` pixels of the key's edge on either side, is *unknown*: there the colour is a mix of
       both sides. ``band = 4`` is two samples of the half-resolution chroma; on the clip 99 % of what the
       refinement changes lies within 4 pixels of the colour key's edge when ``band`` is 8.
    2. In the ``(2·radius+1)²`` window about each unknown pixel: mean and standard deviation of the luma ``Y``
       (BT.601, ``cv2.COLOR_BGR2GRAY``) over the sure-background pixels, ``μ_B, σ_B``, and over the sure-person
       pixels, ``μ_F, σ_F``. Where the window lacks one side (a narrow gap of screen between the legs, whose
       sure part the erosion removed), the window of radius ``2·radius``, then ``4·radius``.
    3. Where both are present and the two sides are told apart by their luma,
       ``|μ_F − μ_B| ≥ min_contrast + spread · (σ_F + σ_B)``, the pixel's coverage follows the compositing
       equation in luma, ``Y = α μ_F + (1 − α) μ_B``: ``α = clip((Y − μ_B) / (μ_F − μ_B), 0, 1)``.
       Elsewhere (clothes as bright as the screen, no window with both sides) the colour key stands:
       ``α = 1 − B``.
       Sure pixels keep the colour key too.

    Nothing here looks at any segmenter's output: it is the frame's own luma against its own colour.

    Args:
        frame: uint8 BGR ``[H, W, 3]`` at the resolution it was filmed (the clip's 1280 × 720).
        band: half-width in pixels of the unknown band about the colour key's edge (≥ 1).
        radius: radius in pixels of the window of local luma statistics (> ``band``, so that it reaches both
            sides).
        min_contrast: the smallest luma difference (levels of 255) between the sides for luma to decide.
        spread: how many of the sides' luma standard deviations must fit in the difference as well.

    Shape:
        ``[H, W, 3]`` uint8 → ``[H, W]`` float32 in [0, 1].
    """
    if band < 1 or radius <= band:
        raise ValueError(f"The 'band' and 'radius' parameters must satisfy 1 <= band < radius, got band={band}, "
                         f"radius={radius} instead")
    bg = chroma_background(frame)
    square = np.ones((2 * band + 1, 2 * band + 1), np.uint8)
    sure_bg = cv2.erode(bg.astype(np.uint8), square, borderType=cv2.BORDER_CONSTANT, borderValue=1).astype(bool)
    sure_fg = cv2.erode((~bg).astype(np.uint8), square, borderType=cv2.BORDER_CONSTANT, borderValue=1).astype(bool)
    unknown = ~sure_bg & ~sure_fg
    Y = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float64)
    mb, sb, mf, sf = (np.zeros(Y.shape) for _ in range(4))
    found = np.zeros(Y.shape, bool)  # both sides seen in a window so far
    for r in (radius, 2 * radius, 4 * radius):  # the first window that holds both sides
        nb, mb_r, sb_r = window_stats(Y, sure_bg, r)
        nf, mf_r, sf_r = window_stats(Y, sure_fg, r)
        new = unknown & ~found & (nb > 0) & (nf > 0)
        for acc, val in ((mb, mb_r), (sb, sb_r), (mf, mf_r), (sf, sf_r)):
            acc[new] = val[new]
        found |= new
    decide = found & (np.abs(mf - mb) >= min_contrast + spread * (sf + sb))
    alpha = (~bg).astype(np.float32)
    a = np.clip((Y[decide] - mb[decide]) / (mf[decide] - mb[decide]), 0.0, 1.0)
    alpha[decide] = a.astype(np.float32)
    return alpha


def person_alpha(frame: np.ndarray, size: tuple[int, int] = SIZE, key: str = "luma") -> np.ndarray:
    """Fraction of each output pixel covered by the person: the full-resolution key, area-averaged to ``size``.

    ``key``: ``"luma"`` (:func:`luma_refined_alpha`, the truth) or ``"chroma"`` (:func:`chroma_background` alone).
    """
    if key not in KEYS:
        raise ValueError(f"The 'key' parameter must be one of {list(KEYS)}, got {key!r} instead")
    fg = luma_refined_alpha(frame) if key == "luma" else (~chroma_background(frame)).astype(np.float32)
    return cv2.resize(fg, size, interpolation=cv2.INTER_AREA)


def load_keyed_clip(path: str | Path, size: tuple[int, int] = SIZE, key: str = "luma"
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(frames [T, H, W, 3] uint8 at size, alpha [T, H, W] float32, truth [T, H, W] bool)`` of a green-screen clip.

    The truth is ``alpha ≥ 0.5`` reduced to its largest person-sized component (specks of compression noise in
    the green are dropped); ``alpha`` is :func:`person_alpha` with ``key``, computed at full resolution and
    area-averaged, so that it is not biased by the downscale.
    """
    full, _ = read_video(path)
    frames = np.stack([cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in full])
    alpha = np.stack([person_alpha(f, size, key) for f in full])
    truth = np.stack([largest_person_component(a >= 0.5, fill_holes=False)[0] for a in alpha])
    return frames, alpha, truth
