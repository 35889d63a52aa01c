"""Test-only helpers for the segmenter tests: the green-screen clip (its keyed truth from
:mod:`torchsil.runtime.greenscreen`), IoU with its loop reference, and the slow loop reference of the luma key."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from torchsil.runtime.greenscreen import KEYS, SIZE, chroma_background, load_keyed_clip  # noqa: F401

REPO = Path(__file__).resolve().parents[1]
CLIP = "video/cg_greenscreen_character_walking_short.avi"


def load_clip(shared_data: Path, size: tuple[int, int] = SIZE, key: str = "luma"
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`torchsil.runtime.greenscreen.load_keyed_clip` of the shared green-screen clip."""
    return load_keyed_clip(shared_data / CLIP, size, key)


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
