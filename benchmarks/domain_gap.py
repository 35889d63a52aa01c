"""How far real silhouettes lie from the training renders, in descriptor space, for three training sets.

For each training set (``plain`` capsule bodies; ``varied``: a sampled body shape and outfit per sequence;
``varied+augment``: the same plus ``augment_silhouettes(REAL_MASKS)``) a descriptor is fitted on its renders
as training does (``fit_descriptor``, k = 100), and for every frame of an evaluation set the distance from its
descriptor z to the nearest training z is taken; the median over frames is reported for

* ``synthetic``: plain renders of a held-out DeepMimic clip (the pipeline's test clip) at azimuth 0;
* ``real``: the green-screen clip, chroma-keyed (HSV green → background, opening and closing, the largest
  person component) and framed as the CLI frames video for the tracker (``training_framing``).

and their ratio real / synthetic (the gap; issue 15's goal is <= 1.5 without losing synthetic accuracy), and
real / the plain set's synthetic distance (which does not move when a set's own synthetic distance does).
``--sets`` also offers ``plain+varied+augment`` (both, twice the masks).

Run from the repository root (about 3 minutes on one idle thread; 12 on the shared 2-core machine):

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=. python benchmarks/domain_gap.py
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=. python benchmarks/domain_gap.py --sets plain plain+varied+augment
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from torchsil.cli.track import training_framing
from torchsil.descriptors.contour import outline_points_batch
from torchsil.descriptors.descriptor import fit_descriptor
from torchsil.mocap.pose import PoseCodec
from torchsil.mocap.sources import align_to_skeleton, load_motion
from torchsil.render.augment import REAL_MASKS
from torchsil.render.camera import Camera
from torchsil.render.dataset import SequenceSpec, build_silhouette_set, vary_sequences
from torchsil.runtime import video as V

VIDEO = "cg_greenscreen_character_walking_short.avi"
TRAIN = ("humanoid3d_walk:x2", "walker/0walk_forward:x2", "walker/turn_left0:x4", "walker/turn_right0:x4")
TEST = "walker/turn_left1:x2"


def find_video() -> Path:
    for root in (Path(__file__).resolve().parents[1].parent / "shared" / "data", Path("/work/shared/data")):
        p = root / "video" / VIDEO
        if p.is_file():
            return p
    raise SystemExit(f"{VIDEO} not found under ../shared/data/video or /work/shared/data/video")


def chroma_key(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Person masks of green-screen frames: not green (OpenCV hue 35-85, saturation >= 60, value >= 30),
    opened and closed with a 5 px ellipse, the largest person-sized component kept."""
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    masks, found = [], []
    for f in frames:
        hsv = cv2.cvtColor(f, cv2.COLOR_BGR2HSV)
        green = cv2.inRange(hsv, (35, 60, 30), (85, 255, 255)) > 0
        fg = (~green).astype(np.uint8)
        fg = cv2.morphologyEx(cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel), cv2.MORPH_CLOSE, kernel)
        person, _ = V.largest_person_component(fg > 0)
        masks.append(person)
        found.append(bool(person.any()))
    return np.stack(masks), np.array(found)


def nn_median(z: torch.Tensor, z_train: torch.Tensor) -> float:
    d = torch.cdist(z.double(), z_train.double())  # [n, N]
    return float(d.min(1).values.median())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=4, help="training azimuths per clip")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sets", nargs="+", default=["plain", "varied", "varied+augment"],
                    choices=["plain", "varied", "varied+augment", "plain+varied+augment"],
                    help="training sets to compare (plain+varied+augment: both, twice the masks)")
    ap.add_argument("--save-masks", type=Path, default=None, help="write the framed real masks to this .npz")
    args = ap.parse_args()
    t0 = time.perf_counter()

    motions = [load_motion(s, fps=30.0) for s in TRAIN]
    motions = [align_to_skeleton(m, motions[0].skeleton) for m in motions]
    test = align_to_skeleton(load_motion(TEST, fps=30.0), motions[0].skeleton)
    codec = PoseCodec.from_motions(motions)
    camera = Camera(image_size=(128, 128))
    views = [360.0 * i / args.views for i in range(args.views)]
    plain = [SequenceSpec(m, az) for m in motions for az in views]
    varied_aug = vary_sequences(plain, args.seed, augment=REAL_MASKS)
    sets = {"plain": plain, "varied": vary_sequences(plain, args.seed), "varied+augment": varied_aug,
            "plain+varied+augment": plain + varied_aug}
    sets = {k: sets[k] for k in args.sets}
    test_set = build_silhouette_set([SequenceSpec(test, 0.0)], codec, camera=camera, use_cache=False,
                                    progress=False)

    frames, _ = V.read_video(find_video(), max_height=360)
    raw, found = chroma_key(frames)
    framing = training_framing(codec, camera)
    real = V.normalise_silhouettes(raw, found, 128, framing.fill, centre=(framing.centre_u, framing.centre_v))
    real = torch.from_numpy(real[found])
    if args.save_masks is not None:
        np.savez_compressed(args.save_masks, masks=real.numpy())
    rp, rv, re_ = outline_points_batch(real, n_points=400)
    rp, rv = rp[~re_], rv[~re_]
    print(f"real: {int(found.sum())}/{len(found)} frames keyed, {len(rp)} with an outline; "
          f"training framing fill {framing.fill:.3f}")

    rows = []
    for name, specs in sets.items():
        s = build_silhouette_set(specs, codec, camera=camera, use_cache=False, progress=False)
        keep = ~s.empty
        desc, _ = fit_descriptor(s.points[keep], s.valid[keep], k=100, seed=args.seed, progress=False)
        with torch.no_grad():
            z_train = desc(s.points[keep], s.valid[keep])
            z_syn = desc(test_set.points[~test_set.empty], test_set.valid[~test_set.empty])
            z_real = desc(rp, rv)
        syn, rl = nn_median(z_syn, z_train), nn_median(z_real, z_train)
        rows.append((name, len(s), syn, rl))
        print(f"  {name:22s} {len(s):5d} training masks: synthetic {syn:.4f}, real {rl:.4f}, ratio {rl / syn:.2f}")

    print(f"\nmedian nearest-training-z distance ({args.views} views, {len(TRAIN)} clips, "
          f"{time.perf_counter() - t0:.0f} s):")
    print(f"{'training set':22s} {'synthetic':>9s} {'real':>8s} {'real/syn':>8s} {'real/plain syn':>14s}")
    base = next((syn for name, _, syn, _ in rows if name == "plain"), rows[0][2])
    for name, _, syn, rl in rows:
        print(f"{name:22s} {syn:9.4f} {rl:8.4f} {rl / syn:8.2f} {rl / base:14.2f}")


if __name__ == "__main__":
    main()
