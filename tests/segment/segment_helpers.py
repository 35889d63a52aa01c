"""Test-only helpers: the green-screen clip's ground truth by chroma key, IoU, a panning-camera composite.

The truth (:func:`person_alpha`, ``key="luma"``): the clip is MPEG-4 with 4:2:0 chroma, colour stored at half
resolution and smeared further by the codec (across an edge Cr / Cb take about 8 pixels of the 720p frame to
change, the luma 3), so a key on colour alone (:func:`chroma_background`) puts its edge where the colour flips,
2–4 pixels inside the person's luma edge all round, and calls the green-tinted edge of the dark clothes and hair
background (docs/segment.md). :func:`luma_refined_alpha` keeps the colour key away from its edge and decides the
pixels near it from the full-resolution luma. ``key="chroma"`` is the colour key alone (the truth before).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
CLIP = "video/cg_greenscreen_character_walking_short.avi"
SIZE = (640, 360)  # (W, H) at which the masks are compared
KEYS = ("luma", "chroma")


def chroma_background(frame: np.ndarray) -> np.ndarray:
    """Green-screen pixels of a BGR frame: green hue (OpenCV H in [35, 85] of 180), saturated (S ≥ 90), not black.

    The screen's shadow is dark but still saturated green, so it counts as background; the person's dark clothes
    are unsaturated, so they do not. Shape: ``[H, W, 3]`` → ``[H, W]`` bool.
    """
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    return (h >= 35) & (h <= 85) & (s >= 90) & (v >= 20)


def _window_stats(values: np.ndarray, mask: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
        nb, mb_r, sb_r = _window_stats(Y, sure_bg, r)
        nf, mf_r, sf_r = _window_stats(Y, sure_fg, r)
        new = unknown & ~found & (nb > 0) & (nf > 0)
        for acc, val in ((mb, mb_r), (sb, sb_r), (mf, mf_r), (sf, sf_r)):
            acc[new] = val[new]
        found |= new
    decide = found & (np.abs(mf - mb) >= min_contrast + spread * (sf + sb))
    alpha = (~bg).astype(np.float32)
    a = np.clip((Y[decide] - mb[decide]) / (mf[decide] - mb[decide]), 0.0, 1.0)
    alpha[decide] = a.astype(np.float32)
    return alpha


def luma_refined_alpha_loop(frame: np.ndarray, band: int = 4, radius: int = 16, min_contrast: float = 20.0,
                            spread: float = 2.0) -> np.ndarray:
    """Slow reference of :func:`luma_refined_alpha`: explicit windows, pixel by pixel (small frames only)."""
    bg = chroma_background(frame)
    H, W = bg.shape
    Y = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float64)

    def window(i, j, r):
        return slice(max(0, i - r), min(H, i + r + 1)), slice(max(0, j - r), min(W, j + r + 1))

    sure_bg = np.zeros((H, W), bool)
    sure_fg = np.zeros((H, W), bool)
    for i in range(H):
        for j in range(W):
            sq = bg[window(i, j, band)]
            sure_bg[i, j], sure_fg[i, j] = bool(sq.all()), bool((~sq).all())
    alpha = (~bg).astype(np.float32)
    for i in range(H):
        for j in range(W):
            if sure_bg[i, j] or sure_fg[i, j]:
                continue
            for r in (radius, 2 * radius, 4 * radius):
                win = window(i, j, r)
                yb, yf = Y[win][sure_bg[win]], Y[win][sure_fg[win]]
                if yb.size and yf.size:
                    break
            else:
                continue
            mb, mf = yb.mean(), yf.mean()
            if abs(mf - mb) >= min_contrast + spread * (yf.std() + yb.std()):
                alpha[i, j] = min(1.0, max(0.0, (Y[i, j] - mb) / (mf - mb)))
    return alpha


def person_alpha(frame: np.ndarray, size: tuple[int, int] = SIZE, key: str = "luma") -> np.ndarray:
    """Fraction of each output pixel covered by the person: the full-resolution key, area-averaged to ``size``.

    ``key``: ``"luma"`` (:func:`luma_refined_alpha`, the truth) or ``"chroma"`` (:func:`chroma_background` alone).
    """
    if key not in KEYS:
        raise ValueError(f"The 'key' parameter must be one of {list(KEYS)}, got {key!r} instead")
    fg = luma_refined_alpha(frame) if key == "luma" else (~chroma_background(frame)).astype(np.float32)
    return cv2.resize(fg, size, interpolation=cv2.INTER_AREA)


def load_clip(shared_data: Path, size: tuple[int, int] = SIZE, key: str = "luma"
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(frames [T, H, W, 3] uint8 at size, alpha [T, H, W] float32, truth [T, H, W] bool)`` of the clip.

    The truth is ``alpha ≥ 0.5`` reduced to its largest person-sized component (specks of compression noise in
    the green are dropped); ``alpha`` is :func:`person_alpha` with ``key``, computed at full resolution and
    area-averaged, so that it is not biased by the downscale.
    """
    from torchsil.runtime.video import largest_person_component, read_video

    full, _ = read_video(shared_data / CLIP)
    frames = np.stack([cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in full])
    alpha = np.stack([person_alpha(f, size, key) for f in full])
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


def screen_colour(frame: np.ndarray, alpha: np.ndarray, radius: int = 8) -> np.ndarray:
    """The green screen's colour behind each pixel: the mean colour of the pure-screen pixels (``alpha == 0``)
    in the ``(2r+1)²`` window about it (then ``4r``, then the whole frame's, where a window has none).

    Shape: ``[H, W, 3]`` uint8, ``[H, W]`` → ``[H, W, 3]`` float64.
    """
    screen = alpha <= 0.0
    out = np.zeros(frame.shape, np.float64)
    done = np.zeros(alpha.shape, bool)
    for r in (radius, 4 * radius):
        n = _window_stats(alpha, screen, r)[0]
        new = ~done & (n > 0)
        for c in range(3):
            out[..., c][new] = _window_stats(frame[..., c], screen, r)[1][new]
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
