"""Compositing a keyed person over other backgrounds: moving-camera clips with a known truth.

From a green-screen clip's frames and matte (:mod:`torchsil.runtime.greenscreen`), :func:`paste` puts the person
over a new background by the compositing equation (un-mixing the screen's colour from the soft edge),
:func:`panning_composite` and :func:`shaking_composite` over a :func:`textured_panorama` that pans (a camera following
the walker) or pans and shakes (hand-held), and :func:`jpeg` adds a real camera's compression. The person's truth
stays the clip's, so a segmenter can be scored where background subtraction cannot work
(``benchmarks/bench_segment.py``, ``tests/runtime/test_segment.py``).

numpy and OpenCV only (torch-free).
"""
from __future__ import annotations

import cv2
import numpy as np

from torchsil.runtime.greenscreen import window_stats

__all__ = ["textured_panorama", "screen_colour", "paste", "blend", "panning_composite", "shaking_composite", "jpeg"]


def textured_panorama(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A wide, cluttered background (colour blotches, fine noise, hard-edged boxes, a tiled floor), uint8 BGR."""
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(50, 210, size=(10, max(2, width // 48), 3)).astype(np.float32)
    bg = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    bg += cv2.resize(rng.normal(0, 14, size=(height // 4, width // 4, 3)).astype(np.float32), (width, height))
    floor = int(0.8 * height)
    bg[floor:] = 0.5 * bg[floor:] + 0.5 * np.float32([140, 150, 160])
    bg[floor:, ::32] *= 0.55
    for _ in range(width // 40):
        x0, y0 = int(rng.integers(0, width - 80)), int(rng.integers(0, floor - 40))
        bg[y0:y0 + int(rng.integers(20, 90)), x0:x0 + int(rng.integers(20, 90))] = rng.uniform(30, 230, 3)
    return np.clip(bg, 0, 255).astype(np.uint8)


def screen_colour(frame: np.ndarray, alpha: np.ndarray, radius: int = 8) -> np.ndarray:
    """The green screen's colour behind each pixel: the mean colour of the pure-screen pixels (``alpha == 0``)
    in the ``(2r+1)²`` window about it (then ``4r``, then the whole frame's, where a window has none).

    Shape: ``[H, W, 3]`` uint8, ``[H, W]`` → ``[H, W, 3]`` float64.
    """
    screen = alpha <= 0.0
    out = np.zeros(frame.shape, np.float64)
    done = np.zeros(alpha.shape, bool)
    for r in (radius, 4 * radius):
        n = window_stats(alpha, screen, r)[0]
        new = ~done & (n > 0)
        for c in range(3):
            out[..., c][new] = window_stats(frame[..., c], screen, r)[1][new]
        done |= new
    if (~done).any():
        out[~done] = frame[screen].mean(0) if screen.any() else 0.0
    return out


def paste(frame: np.ndarray, alpha: np.ndarray, background: np.ndarray) -> np.ndarray:
    """The keyed person of ``frame`` over ``background``, by the compositing equation.

    The frame is ``I = α F + (1 − α) G`` (person ``F``, screen ``G``: :func:`screen_colour`); the composite is
    ``α F + (1 − α) B = I + (1 − α) (B − G)``: an edge pixel keeps the person's share of its colour and trades
    the screen's share for the new background's. ``α = 1``: the frame's pixel; ``α = 0``: the background's.

    Shape: ``[H, W, 3]`` uint8, ``[H, W]`` float in [0, 1], ``[H, W, 3]`` → ``[H, W, 3]`` uint8.
    """
    a = alpha[..., None].astype(np.float64)
    out = frame + (1.0 - a) * (np.asarray(background, np.float64) - screen_colour(frame, alpha))
    out[alpha <= 0.0] = background[alpha <= 0.0]
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def blend(frame: np.ndarray, alpha: np.ndarray, background: np.ndarray) -> np.ndarray:
    """The plain alpha blend ``α I + (1 − α) B`` (the composites before :func:`paste`: an edge pixel keeps part of
    the screen's colour). Shape: as :func:`paste`."""
    a = alpha[..., None]
    return np.clip(a * frame + (1 - a) * background, 0, 255).astype(np.uint8)


def panning_composite(frames: np.ndarray, alpha: np.ndarray, pan_px: int = 9, seed: int = 0, unmix: bool = True
                      ) -> np.ndarray:
    """The keyed person over a background that pans ``pan_px`` pixels per frame (a camera following the walker).

    The person is pasted with its soft key edges (:func:`paste`; ``unmix=False``: :func:`blend`, the composites
    before) onto a window of :func:`textured_panorama` that slides right by ``pan_px`` per frame; the person's
    truth is unchanged (the clip's). Returns ``[T, H, W, 3]`` uint8.
    """
    T, H, W = alpha.shape
    pano = textured_panorama(H, W + pan_px * T + 1, seed)
    out = np.empty_like(frames)
    for t in range(T):
        bg = pano[:, pan_px * t:pan_px * t + W].astype(np.float32)
        out[t] = paste(frames[t], alpha[t], bg) if unmix else blend(frames[t], alpha[t], bg)
    return out


def jpeg(frames: np.ndarray, quality: int = 75) -> np.ndarray:
    """Each frame through a JPEG encode / decode (the blocking and chroma loss of real footage)."""
    return np.stack([cv2.imdecode(cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_COLOR)
                     for f in frames])


def shaking_composite(frames: np.ndarray, alpha: np.ndarray, seed: int = 1, pan_px: int = 6, shake_px: int = 15,
                      dark: bool = False, blur: float = 0.0, unmix: bool = True) -> np.ndarray:
    """The keyed person over a background that pans ``pan_px`` per frame and shakes (a hand-held camera).

    Each frame's background window of :func:`textured_panorama` moves right by ``pan_px`` plus a random
    ``[0, 20)`` px and jumps up or down by up to ``shake_px``. ``dark``: a low-contrast background (greyed, dark
    blue-grey like the person's trousers); ``blur``: a Gaussian blur of the background (σ px, depth of field);
    ``unmix``: as :func:`panning_composite`. The person's truth is unchanged. Returns ``[T, H, W, 3]`` uint8.
    """
    T, H, W = alpha.shape
    rng = np.random.default_rng(seed)
    pano = textured_panorama(H + 2 * shake_px + 10, W + pan_px * T + 30, seed).astype(np.float32)
    if dark:
        pano = 0.35 * pano.mean(2, keepdims=True) + 0.25 * pano + np.float32([60, 45, 35])
    if blur:
        pano = cv2.GaussianBlur(pano, (0, 0), blur)
    out = np.empty_like(frames)
    for t in range(T):
        dx, dy = pan_px * t + int(rng.integers(0, 20)), shake_px + int(rng.integers(-shake_px, shake_px + 1))
        window = pano[dy:dy + H, dx:dx + W]
        out[t] = paste(frames[t], alpha[t], window) if unmix else blend(frames[t], alpha[t], window)
    return out
