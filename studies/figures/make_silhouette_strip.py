"""Write ``docs/silhouettes.png``: a DeepMimic walk seen from several azimuths, then one frame per corruption.

Run from the repository root:

    python studies/figures/make_silhouette_strip.py            # -> docs/silhouettes.png
    python studies/figures/make_silhouette_strip.py --out /tmp/strip.png --size 160
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.render.corrupt import corrupt_silhouettes
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.render.silhouettes import render_silhouettes, standing_centre

AZIMUTHS = (0.0, 60.0, 120.0, 180.0)  # degrees; DeepMimic faces +x, so 90 is the front view
CORRUPTIONS = (("holes", 0.15), ("shadow", 0.3), ("ragged", 0.15), ("bar", 0.15))


def silhouette_strip(size: int = 128, seed: int = 0) -> np.ndarray:
    """The strip as a uint8 image (white body on black, a grey label under each panel).

    Shape:
        ``[size + 18, 8 * (size + 2)]``.
    """
    motion = load_deepmimic("humanoid3d_walk")
    body = body_model(motion.skeleton)
    pts = body_points(motion)
    frames = torch.tensor([4, 12, 20, 28, 8, 16, 24, 32]) % pts.shape[0]
    az = torch.tensor(AZIMUTHS + (90.0, 30.0, 150.0, 90.0), dtype=pts.dtype)
    sel = pts[frames]
    masks = render_silhouettes(sel, body, az, camera=Camera(image_size=(size, size)), up=motion.skeleton.up,
                               height=body.stature, target=standing_centre(sel, body, motion.skeleton.up))
    labels = [f"az {a:g}" for a in AZIMUTHS]
    for i, (mode, strength) in enumerate(CORRUPTIONS):
        k = len(AZIMUTHS) + i
        masks[k] = corrupt_silhouettes(masks[k: k + 1], mode, strength, seed=seed + i)[0]
        labels.append(f"{mode} {strength:g}")
    panels = []
    for m, label in zip(masks, labels):
        panel = np.zeros((size + 18, size + 2), np.uint8)
        panel[1: size + 1, 1: size + 1] = m.numpy().astype(np.uint8) * 255
        panel[0, :], panel[size + 1, :], panel[:, 0], panel[:, -1] = 90, 90, 90, 90
        cv2.putText(panel, label, (4, size + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, 170, 1, cv2.LINE_AA)
        panels.append(panel)
    return np.concatenate(panels, axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/silhouettes.png")
    ap.add_argument("--size", type=int, default=128, help="panel height = width in pixels")
    args = ap.parse_args()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    strip = silhouette_strip(args.size)
    if not cv2.imwrite(str(out), strip, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise SystemExit(f"could not write {out}")
    print(f"wrote {out} ({strip.shape[1]}x{strip.shape[0]}, {out.stat().st_size / 1024:.1f} KB)")


if __name__ == "__main__":
    main()
