"""The README's silhouette strip: it renders, every panel holds one person, and the committed PNG is small."""
from __future__ import annotations

from pathlib import Path

import cv2
import make_silhouette_strip
import numpy as np

REPO = Path(__file__).resolve().parents[2]


def test_strip(tmp_path):
    size = 96
    strip = make_silhouette_strip.silhouette_strip(size)
    assert strip.shape == (size + 18, 8 * (size + 2)) and strip.dtype == np.uint8
    for k in range(8):
        panel = strip[1: size + 1, k * (size + 2) + 1: (k + 1) * (size + 2) - 1] == 255
        n, _, stats, _ = cv2.connectedComponentsWithStats(panel.astype(np.uint8), connectivity=8)
        big = [s for s in stats[1:] if s[4] > 0.02 * panel.sum()]
        assert len(big) >= 1 and panel.mean() > 0.03, k  # a person (a bar may cut it in two)
        rows = np.nonzero(panel.any(1))[0]
        assert rows.max() - rows.min() > 0.6 * size  # standing, about fill = 0.8 of the height
    assert cv2.imwrite(str(tmp_path / "silhouette_strip.png"), strip)


def test_committed_strip_is_small():
    png = REPO / "docs" / "silhouettes.png"
    assert png.is_file() and png.stat().st_size < 100_000
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape[1] == 8 * (img.shape[0] - 18 + 2)  # eight square panels + labels
