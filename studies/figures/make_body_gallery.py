"""docs/bodies.png: one walking pose under sampled bodies and outfits (front and side), and a row of augmentations.

Rows: (1) the plain body and named outfits seen from the side, (2) the same from the front, (3-4) bodies and
outfits sampled with ``sample_body_shape`` / ``sample_outfit`` (seeds 0..N-1) from the side and 45°, (5) the plain
body's side view through ``augment_silhouettes(REAL_MASKS)`` with seeds 0..N-1, (6) the plain body (side, front)
and the ``clothed`` appearance copies of training (``torchsil.training.domain_gap.clothed_outfits(3)``: clothing
ease 0.010, 0.015, 0.020 statures, shoes) from the side, at 45° and from the front.

Run from the repository root (the default ``--out`` is relative to it):

    OMP_NUM_THREADS=1 python studies/figures/make_body_gallery.py
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.render.augment import REAL_MASKS, augment_silhouettes
from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.render.silhouettes import render_silhouettes, standing_centre
from torchsil.render.variation import Outfit, sample_body_shape, sample_outfit
from torchsil.training.domain_gap import clothed_outfits

NAMED = [("plain", None), ("skirt", Outfit(legwear="skirt", hem=0.5)), ("dress", Outfit(legwear="skirt", hem=1.0)),
         ("coat", Outfit(coat=0.6)), ("loose", Outfit(legwear="loose", looseness=1.5)),
         ("long hair", Outfit(hair="long")), ("bun", Outfit(hair="bun")), ("ponytail", Outfit(hair="ponytail")),
         ("handbag", Outfit(bag="handbag")), ("shoulder bag", Outfit(bag="shoulder_bag")),
         ("backpack", Outfit(bag="backpack"))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/bodies.png"))
    ap.add_argument("--frame", type=int, default=10, help="frame of the DeepMimic walk")
    ap.add_argument("--size", type=int, default=128, help="tile side in pixels (the training renders are 128)")
    args = ap.parse_args()

    m = load_deepmimic("humanoid3d_walk")
    sk = m.skeleton
    pts = body_points(m)[args.frame: args.frame + 1]
    cam = Camera(image_size=(args.size, args.size))
    N = len(NAMED)

    def tile(body, az: float) -> np.ndarray:
        mk = render_silhouettes(pts, body, torch.tensor([az], dtype=torch.float64), camera=cam, up=sk.up,
                                height=body.stature, target=standing_centre(pts, body, sk.up))
        return mk[0].numpy()

    rows = [[tile(body_model(sk, outfit=o), 0.0) for _, o in NAMED],
            [tile(body_model(sk, outfit=o), 90.0) for _, o in NAMED]]
    sampled = [body_model(sk, shape=sample_body_shape(torch.Generator().manual_seed(s)),
                          outfit=sample_outfit(torch.Generator().manual_seed(1000 + s))) for s in range(N)]
    rows.append([tile(b, 0.0) for b in sampled])
    rows.append([tile(b, 45.0) for b in sampled])
    plain = torch.from_numpy(np.stack([rows[0][0]] * N))
    rows.append(list(augment_silhouettes(plain, REAL_MASKS, seed=0).numpy()))
    clothed = [body_model(sk, outfit=o) for o in clothed_outfits(3)]
    row = [rows[0][0], rows[1][0]] + [tile(b, az) for az in (0.0, 45.0, 90.0) for b in clothed]
    rows.append(row[:N] + [np.zeros_like(row[0])] * (N - len(row)))

    gap = 4
    H = args.size + 14
    img = np.full((len(rows) * (H + gap), N * (args.size + gap)), 255, np.uint8)
    for r, row in enumerate(rows):
        for c, t in enumerate(row):
            y, x = r * (H + gap) + 14, c * (args.size + gap)
            img[y: y + args.size, x: x + args.size] = np.where(t, 0, 235)
            if r == 0:
                cv2.putText(img, NAMED[c][0], (x + 2, 10), cv2.FONT_HERSHEY_SIMPLEX, 0.33, 0, 1, cv2.LINE_AA)
        label = ["named outfits, side", "named outfits, front", "sampled bodies + outfits, side",
                 "sampled, 45 deg", "augmentations (REAL_MASKS)",
                 "plain side, front | clothed copies (ease 0.010, 0.015, 0.020): side, 45 deg, front"][r]
        if r > 0:
            cv2.putText(img, label, (2, r * (H + gap) + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.33, 0, 1, cv2.LINE_AA)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {args.out} ({img.shape[1]}x{img.shape[0]})")


if __name__ == "__main__":
    main()
