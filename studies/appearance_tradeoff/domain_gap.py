"""How far real silhouettes lie from the training renders, in descriptor space, for several training sets.

For each training set a descriptor is fitted on its renders as training does (``fit_descriptor``, k = 100), and
for every frame of an evaluation set the distance from its descriptor z to the nearest training z is taken; the
median over frames is reported. Training sets (``--sets``):

* ``plain``: the capsule body; ``varied``: a sampled body shape and outfit per sequence;
  ``varied+augment``: the same plus ``augment_silhouettes(REAL_MASKS)``; ``plain+varied(+augment)``: both;
* ``plain+clothed`` / ``plain+clothed2``: the plain renders plus one / two ``appearance_kind="clothed"`` copies
  (the same body in everyday clothes, clothing ease 0.015 / 0.010 and 0.020 statures a side, shoes), exactly as
  ``torchsil train --appearance-copies N --appearance-kind clothed`` builds them.

Evaluation sets:

* ``synthetic``: plain renders of a held-out DeepMimic clip (the pipeline's test clip) at azimuth 0;
* ``chroma``: the green-screen clip, chroma-keyed (HSV green → background, opening and closing, the largest
  person component) and framed as the CLI frames video for the tracker
  (:func:`torchsil.render.framing.training_framing`);
* ``segmenter``: the same clip through the learned segmenter (``torchsil.runtime.segment``, when installed);
* ``corrupted``: the synthetic test renders, each frame corrupted by one of holes / shadow / ragged edges
  (``corrupt_silhouettes``, strength 0.1, the mode cycling with the frame).

For each real set: ``ratio`` = real / synthetic (the gap; issue 15's goal is <= 1.5 without losing synthetic
accuracy), and real / the plain set's synthetic distance (which does not move when a set's own synthetic
distance does). ``--save-masks DIR`` writes the framed real sets as ``DIR/<name>.npz`` (``--real-masks`` input).

About 3 minutes per set on one idle thread; 2-3x that on the shared machine (docs/studies/appearance_tradeoff.md):

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python studies/appearance_tradeoff/domain_gap.py
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python studies/appearance_tradeoff/domain_gap.py --sets plain varied+augment
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from torchsil.descriptors.contour import outline_points_batch
from torchsil.descriptors.descriptor import fit_descriptor
from torchsil.mocap.pose import PoseCodec
from torchsil.mocap.sources import align_to_skeleton, load_motion
from torchsil.render.augment import REAL_MASKS
from torchsil.render.camera import Camera
from torchsil.render.corrupt import corrupt_silhouettes
from torchsil.render.dataset import SequenceSpec, build_silhouette_set, vary_sequences
from torchsil.render.framing import training_framing
from torchsil.runtime.background import largest_person_component
from torchsil.runtime.video import read_video
from torchsil.training.config import TrainConfig
from torchsil.training.domain_gap import training_specs

SETS = ("plain", "varied", "varied+augment", "plain+varied", "plain+varied+augment", "plain+clothed",
        "plain+clothed2")
CORRUPTIONS = ("holes", "shadow", "ragged")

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
        person, _ = largest_person_component(fg > 0)
        masks.append(person)
        found.append(bool(person.any()))
    return np.stack(masks), np.array(found)


def nn_median(z: torch.Tensor, z_train: torch.Tensor) -> float:
    d = torch.cdist(z.double(), z_train.double())  # [n, N]
    return float(d.min(1).values.median())


def learned_masks(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The learned segmenter's person masks of the frames (None when its models are not installed)."""
    from torchsil.runtime import segment as S
    if not S.learned_available():
        return None
    masks = np.asarray(S.segment_frames(frames, S.make_segmenter("learned"), progress=False)) > 0
    return masks, masks.reshape(len(masks), -1).any(1)


def corrupted(masks: torch.Tensor, seed: int) -> np.ndarray:
    """Each frame corrupted by one of :data:`CORRUPTIONS` (cycling), strength 0.1."""
    out = masks.clone()
    for i, mode in enumerate(CORRUPTIONS):
        out[i::len(CORRUPTIONS)] = corrupt_silhouettes(masks[i::len(CORRUPTIONS)], mode, 0.1, seed=seed + i)
    return out.numpy()


def training_set_specs(name: str, plain: list[SequenceSpec], motions, views, seed: int) -> list[SequenceSpec]:
    if name.startswith("plain+clothed"):
        n = 2 if name.endswith("2") else 1
        return training_specs(TrainConfig(appearance_copies=n, appearance_kind="clothed", appearance_seed=seed),
                              motions, views)
    varied = vary_sequences(plain, seed, augment=REAL_MASKS if name.endswith("augment") else None)
    return plain + varied if name.startswith("plain+") else (plain if name == "plain" else varied)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=4, help="training azimuths per clip")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sets", nargs="+", default=["plain", "plain+varied", "plain+clothed", "plain+clothed2"],
                    choices=SETS, help="training sets to compare")
    ap.add_argument("--save-masks", type=Path, default=None, help="write the framed real sets to DIR/<name>.npz")
    args = ap.parse_args()
    t0 = time.perf_counter()

    motions = [load_motion(s, fps=30.0) for s in TRAIN]
    motions = [align_to_skeleton(m, motions[0].skeleton) for m in motions]
    test = align_to_skeleton(load_motion(TEST, fps=30.0), motions[0].skeleton)
    codec = PoseCodec.from_motions(motions)
    camera = Camera(image_size=(128, 128))
    views = [360.0 * i / args.views for i in range(args.views)]
    plain = [SequenceSpec(m, az) for m in motions for az in views]
    test_set = build_silhouette_set([SequenceSpec(test, 0.0)], codec, camera=camera, use_cache=False,
                                    progress=False)

    frames, _ = read_video(find_video(), max_height=360)
    framing = training_framing(codec, camera)
    raw_sets = {"chroma": chroma_key(frames)}
    learned = learned_masks(frames)
    if learned is not None:
        raw_sets["segmenter"] = learned
    real = {}
    for name, (raw, found) in raw_sets.items():
        framed = framing.normalise(raw, found)
        real[name] = framed[found]
    real["corrupted"] = corrupted(test_set.masks, args.seed)
    if args.save_masks is not None:
        args.save_masks.mkdir(parents=True, exist_ok=True)
        for name, m in real.items():
            np.savez_compressed(args.save_masks / f"{name}.npz", masks=m)
    outlines = {}
    for name, m in real.items():
        rp, rv, re_ = outline_points_batch(torch.from_numpy(np.ascontiguousarray(m)), n_points=400)
        outlines[name] = (rp[~re_], rv[~re_])
        print(f"real set {name}: {len(m)} frames, {int((~re_).sum())} with an outline")
    print(f"training framing fill {framing.fill:.3f}")

    rows = []
    for name in args.sets:
        s = build_silhouette_set(training_set_specs(name, plain, motions, views, args.seed), codec, camera=camera,
                                 use_cache=False, progress=False)
        keep = ~s.empty
        desc, _ = fit_descriptor(s.points[keep], s.valid[keep], k=100, seed=args.seed, progress=False)
        with torch.no_grad():
            z_train = desc(s.points[keep], s.valid[keep])
            syn = nn_median(desc(test_set.points[~test_set.empty], test_set.valid[~test_set.empty]), z_train)
            dist = {r: nn_median(desc(p, v), z_train) for r, (p, v) in outlines.items()}
        rows.append((name, len(s), syn, dist))
        print(f"  {name:22s} {len(s):5d} training masks: synthetic {syn:.4f}, "
              + ", ".join(f"{r} {d:.4f} ({d / syn:.2f})" for r, d in dist.items()), flush=True)

    print(f"\nmedian nearest-training-z distance ({args.views} views, {len(TRAIN)} clips, "
          f"{time.perf_counter() - t0:.0f} s); ratio = real / synthetic, [real / plain synthetic]:")
    print(f"{'training set':22s} {'masks':>6s} {'synthetic':>9s} " + " ".join(f"{r:>22s}" for r in outlines))
    base = next((syn for name, _, syn, _ in rows if name == "plain"), rows[0][2])
    for name, n, syn, dist in rows:
        print(f"{name:22s} {n:6d} {syn:9.4f} " + " ".join(
            f"{d:8.4f} {d / syn:5.2f}x [{d / base:4.2f}]".rjust(22) for d in dist.values()))


if __name__ == "__main__":
    main()
