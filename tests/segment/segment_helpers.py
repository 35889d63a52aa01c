"""Test-only helpers: the green-screen clip's ground truth by chroma key, IoU, a panning-camera composite."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
CLIP = "video/cg_greenscreen_character_walking_short.avi"
SIZE = (640, 360)  # (W, H) at which the masks are compared


def chroma_background(frame: np.ndarray) -> np.ndarray:
    """Green-screen pixels of a BGR frame: green hue (OpenCV H in [35, 85] of 180), saturated (S ≥ 90), not black.

    The screen's shadow is dark but still saturated green, so it counts as background; the person's dark clothes
    are unsaturated, so they do not. Shape: ``[H, W, 3]`` → ``[H, W]`` bool.
    """
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    return (h >= 35) & (h <= 85) & (s >= 90) & (v >= 20)


def person_alpha(frame: np.ndarray, size: tuple[int, int] = SIZE) -> np.ndarray:
    """Fraction of each output pixel covered by the person: the full-resolution key, area-averaged to ``size``."""
    fg = (~chroma_background(frame)).astype(np.float32)
    return cv2.resize(fg, size, interpolation=cv2.INTER_AREA)


def load_clip(shared_data: Path, size: tuple[int, int] = SIZE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(frames [T, H, W, 3] uint8 at size, alpha [T, H, W] float32, truth [T, H, W] bool)`` of the clip.

    The truth is ``alpha ≥ 0.5`` reduced to its largest person-sized component (specks of compression noise in
    the green are dropped), computed at full resolution and area-averaged, so that it is not biased by the
    downscale.
    """
    from torchsil.runtime.video import largest_person_component, read_video

    full, _ = read_video(shared_data / CLIP)
    frames = np.stack([cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in full])
    alpha = np.stack([person_alpha(f, size) for f in full])
    truth = np.stack([largest_person_component(a >= 0.5, fill_holes=False)[0] for a in alpha])
    return frames, alpha, truth


def iou(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-frame intersection over union (1 where both are empty). Shape: ``[T, H, W]`` twice → ``[T]``."""
    inter = (pred & truth).reshape(len(pred), -1).sum(1)
    union = (pred | truth).reshape(len(pred), -1).sum(1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def iou_loop(pred: np.ndarray, truth: np.ndarray) -> list[float]:
    """Slow reference of :func:`iou`: pixel by pixel."""
    out = []
    for p, t in zip(pred, truth):
        i = u = 0
        for a, b in zip(p.ravel().tolist(), t.ravel().tolist()):
            i += a and b
            u += a or b
        out.append(i / u if u else 1.0)
    return out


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


def panning_composite(frames: np.ndarray, alpha: np.ndarray, pan_px: int = 9, seed: int = 0) -> np.ndarray:
    """The keyed person over a background that pans ``pan_px`` pixels per frame (a camera following the walker).

    The person is alpha-blended (soft key edges) onto a window of :func:`textured_panorama` that slides right by
    ``pan_px`` per frame; the person's truth is unchanged (the clip's). Returns ``[T, H, W, 3]`` uint8.
    """
    T, H, W = alpha.shape
    pano = textured_panorama(H, W + pan_px * T + 1, seed)
    out = np.empty_like(frames)
    for t in range(T):
        bg = pano[:, pan_px * t:pan_px * t + W].astype(np.float32)
        a = alpha[t][..., None]
        out[t] = np.clip(a * frames[t] + (1 - a) * bg, 0, 255).astype(np.uint8)
    return out


def jpeg(frames: np.ndarray, quality: int = 75) -> np.ndarray:
    """Each frame through a JPEG encode / decode (the blocking and chroma loss of real footage)."""
    return np.stack([cv2.imdecode(cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_COLOR)
                     for f in frames])


def shaking_composite(frames: np.ndarray, alpha: np.ndarray, seed: int = 1, pan_px: int = 6, shake_px: int = 15,
                      dark: bool = False, blur: float = 0.0) -> np.ndarray:
    """The keyed person over a background that pans ``pan_px`` per frame and shakes (a hand-held camera).

    Each frame's background window of :func:`textured_panorama` moves right by ``pan_px`` plus a random
    ``[0, 20)`` px and jumps up or down by up to ``shake_px``. ``dark``: a low-contrast background (greyed, dark
    blue-grey like the person's trousers); ``blur``: a Gaussian blur of the background (σ px, depth of field).
    The person's truth is unchanged. Returns ``[T, H, W, 3]`` uint8.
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
        a = alpha[t][..., None]
        out[t] = np.clip(a * frames[t] + (1 - a) * pano[dy:dy + H, dx:dx + W], 0, 255).astype(np.uint8)
    return out
