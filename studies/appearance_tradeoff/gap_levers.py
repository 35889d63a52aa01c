"""What else moves real silhouettes towards the training renders (issue 15), beyond the default's clothed copy.

The reduced configuration of ``domain_gap.py`` (4 DeepMimic clips × 4 views, the camera sweeping
about each view as training does, the held-out ``walker/turn_left1`` as the synthetic test). The reference is
the default recipe: the plain renders plus one clothed copy. Each *lever* changes that set in one way and is
measured twice, with descriptor seeds 0 and 1 (k-means and the shape-context subsample), since the synthetic
test's own distance moves by about ±0.002 from seed to seed:

* ``+clothed2``: a second clothed copy (ease 0.010 and 0.020 instead of one at 0.015), the reference for
  "any extra copy of every motion × view";
* ``+build:NAME``: an extra clothed copy in one fixed build on every motion × view (``heavy``, ``slim``,
  ``broad``, ``head``, ``tall``, ``loose`` trousers);
* ``+elevation:±10``: an extra clothed copy seen from 10° above / below;
* ``+pose``: an extra plain copy whose motions are varied (:func:`vary_pose`: arm swing ×0.6-1.5, elbows bent
  up to 30° more, legs ×0.85-1.15, spine ×0.5-1.5, small fixed offsets; one draw per sequence);
  ``pose-clothed``: the clothed copy's motions varied instead;
* ``augment``: the clothed copy through ``augment_silhouettes(REAL_MASKS)``;
* ``desc:K=V``: a descriptor setting changed (``fit_descriptor`` keyword);
* ``canon:OP``: every mask (training, synthetic test and real) through one morphological operation before
  its outline (``close2``, ``open2``, ``blur2``: a 2 px disc, or a σ = 2 px blur thresholded at 0.5);
* ``mesh-bare`` / ``mesh-for-clothed`` / ``+mesh``: a realistic body, MakeHuman's mesh from the ``anny`` wheel
  (:mod:`mesh_body`, ``pip install anny``; skipped when it is absent) posed by the same motions and swept views,
  framed as real masks are: the bare male mesh in place of the clothed copy; the same dilated by 1 px (about
  the clothed copy's ease) in its place; and male and female meshes, dilated by 1 px, added to the reference;
* ``oracle``: the other real set's frames added to the training set: the chroma key's frames are matched
  against the segmenter's masks of the same video, and the other way round. This is the floor that a
  perfect rendering of this person in these poses would reach, with the two segmentations' disagreement left.

For each lever the table gives the synthetic test's and each real set's median nearest-training-z distance,
the ratio (real / synthetic, the issue's gap), and how much closer (−) or farther (+) the real frames are than
with the reference set, in per cent of the reference distance. A ratio can fall because the synthetic test
moves away (a coarser descriptor or a morphological canonicalisation does that); the last columns say
whether the real frames moved. ``--plot PATH`` draws synthetic against real distance for every lever.

Run from the repository root (about 15 minutes on one idle thread for every lever, the mesh levers included; the
first mesh run adds about 90 s while anny builds its body, cached after):

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python studies/appearance_tradeoff/gap_levers.py \
        --plot docs/studies/gap_levers.png
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python studies/appearance_tradeoff/gap_levers.py --levers reference +pose
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from domain_gap import TEST, TRAIN, chroma_key, find_video, learned_masks, nn_median  # the study's own module

from torchsil.descriptors.contour import outline_points_batch
from torchsil.descriptors.descriptor import fit_descriptor
from torchsil.mocap.motion import Motion
from torchsil.mocap.pose import PoseCodec
from torchsil.mocap.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from torchsil.mocap.sources import align_to_skeleton, load_motion
from torchsil.render.augment import REAL_MASKS
from torchsil.render.camera import Camera
from torchsil.render.dataset import SequenceSpec, build_silhouette_set
from torchsil.render.variation import BodyShape, Outfit
from torchsil.render.framing import training_framing
from torchsil.runtime.video import read_video
from torchsil.training.config import TrainConfig
from torchsil.training.domain_gap import CLOTHED_SHOES, sweep_views, training_specs

VIEWS = 4
SEEDS = (0, 1)
CLOTHES = Outfit(ease=0.015, shoes=CLOTHED_SHOES)
#: fixed builds for ``+build:NAME`` (each worn with the default clothed copy's clothes)
BUILDS = {
    "heavy": (BodyShape(girth=1.15, limbs=1.15, shoulders=1.08, hips=1.05), CLOTHES),
    "slim": (BodyShape(girth=0.92, limbs=0.92, shoulders=0.95, hips=1.05), CLOTHES),
    "broad": (BodyShape(shoulders=1.15, girth=1.1), CLOTHES),
    "head": (BodyShape(head=1.15), CLOTHES),
    "tall": (BodyShape(height=1.08), CLOTHES),
    "loose": (BodyShape(), replace(CLOTHES, legwear="loose")),
}
CANON = ("close2", "open2", "blur2")
DESC = ("k=50", "k=200", "sigma_scale=1.0", "n_neighbours=10", "r_outer=0.35", "r_outer=0.5", "r_inner=0.04")
LEVERS = (["reference", "+clothed2"] + [f"+build:{b}" for b in BUILDS] + ["+elevation:10", "+elevation:-10",
          "+pose", "pose-clothed", "augment"] + [f"desc:{d}" for d in DESC] + [f"canon:{c}" for c in CANON]
          + ["mesh-bare", "mesh-for-clothed", "+mesh", "oracle"])
MESH_LEVERS = ("mesh-bare", "mesh-for-clothed", "+mesh")

#: the joint groups :func:`vary_pose` scales together (joint names containing one of the words)
POSE_GROUPS = {"arm": ("shoulder", "elbow"), "leg": ("hip", "knee", "ankle"), "spine": ("chest", "neck")}


def _chordal_mean(R: torch.Tensor) -> torch.Tensor:
    """The rotation nearest (Frobenius) to the mean of rotations ``R [T, 3, 3]``."""
    U, _, Vt = torch.linalg.svd(R.mean(0))
    if torch.det(U @ Vt) < 0:
        U = U * torch.tensor([1.0, 1.0, -1.0], dtype=U.dtype)
    return U @ Vt


def vary_pose(motion: Motion, seed: int, *, arm=(0.6, 1.5), leg=(0.85, 1.15), spine=(0.5, 1.5),
              offset_deg=None, elbow_bend_deg=(0.0, 30.0)) -> Motion:
    """The clip with each joint group's motion scaled about its mean and a small fixed offset added.

    For a 3-channel joint with local rotations R(t) and chordal mean M: R'(t) = O · M · exp(s · log(Mᵀ R(t))),
    s drawn per group (``arm``, ``leg``, ``spine`` ranges), O a rotation by up to ``offset_deg[group]`` about a
    random axis. A 1-channel joint (knee, elbow) scales its angle about its mean the same way; an elbow bends
    by up to ``elbow_bend_deg`` more, a knee by up to ± the leg offset (kept on its side of straight). The root
    (heading, tilt, position) is unchanged. One seeded CPU generator draws everything.
    """
    offset_deg = offset_deg or {"arm": 12.0, "leg": 4.0, "spine": 8.0}
    g = torch.Generator().manual_seed(int(seed))

    def uniform(lo: float, hi: float) -> float:
        return lo + (hi - lo) * float(torch.rand((), generator=g, dtype=torch.float64))

    scale = {"arm": uniform(*arm), "leg": uniform(*leg), "spine": uniform(*spine)}
    R = motion.local_rotations()
    R_new = R.clone()
    euler = motion.euler_deg.clone()
    for j, (name, order) in enumerate(zip(motion.skeleton.joint_names, motion.skeleton.rotation_orders)):
        group = next((k for k, words in POSE_GROUPS.items() if any(w in name for w in words)), None)
        if group is None:
            continue
        s = scale[group]
        if len(order) == 3:
            M = _chordal_mean(R[:, j])
            w = matrix_to_axis_angle(M.T @ R[:, j])  # [T, 3] radians
            axis = torch.randn(3, generator=g, dtype=R.dtype)
            O = axis_angle_to_matrix(axis / axis.norm() * math.radians(uniform(0.0, offset_deg[group])))
            R_new[:, j] = O @ M @ axis_angle_to_matrix(s * w)
        else:
            a = euler[:, j, 0]
            b = a.mean() + s * (a - a.mean())
            if "elbow" in name:
                b = (b + uniform(*elbow_bend_deg)).clamp(0.0, 150.0)
            elif "knee" in name:
                b = (b + uniform(-offset_deg[group], offset_deg[group])).clamp(-150.0, 0.0)
            euler[:, j, 0] = b
    euler = motion._euler_from_matrices(R_new, motion.euler_deg[0], euler)
    return motion._replace(motion.root_positions, euler, name=f"{motion.name}~pose{seed}")


def canonical(masks: np.ndarray, op: str) -> np.ndarray:
    """``masks [B, H, W]`` through one of :data:`CANON` (bool out)."""
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    out = []
    for m in np.asarray(masks).astype(np.uint8):
        if op == "close2":
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, disc)
        elif op == "open2":
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, disc)
        elif op == "blur2":
            m = (cv2.GaussianBlur(m.astype(np.float32), (0, 0), 2.0) > 0.5).astype(np.uint8)
        else:
            raise ValueError(f"'op' must be one of {CANON}, got {op!r}")
        out.append(m)
    return np.stack(out).astype(bool)


def outlines(masks) -> tuple[torch.Tensor, torch.Tensor]:
    p, v, empty = outline_points_batch(torch.as_tensor(np.ascontiguousarray(np.asarray(masks))), n_points=400)
    return p[~empty], v[~empty]


class Setup:
    """The clips, the reference training specs (unswept), the synthetic test and the framed real masks."""

    def __init__(self) -> None:
        motions = [load_motion(s, fps=30.0) for s in TRAIN]
        self.motions = [align_to_skeleton(m, motions[0].skeleton) for m in motions]
        test = align_to_skeleton(load_motion(TEST, fps=30.0), self.motions[0].skeleton)
        self.codec = PoseCodec.from_motions(self.motions)
        self.camera = Camera(image_size=(128, 128))
        self.views = [360.0 * i / VIEWS for i in range(VIEWS)]
        self.config = TrainConfig(appearance_copies=1, appearance_kind="clothed")
        # the training recipe without its sweep, so extra copies can join the sweep's phase sequence after it
        self.base_specs = training_specs(replace(self.config, view_sweep=0.0), self.motions, self.views)
        self.plain_specs = self.base_specs[: len(self.base_specs) // 2]
        self.test_masks = build_silhouette_set([SequenceSpec(test, 0.0)], self.codec, camera=self.camera,
                                               use_cache=False, progress=False).masks.numpy()
        frames, _ = read_video(find_video(), max_height=360)
        framing = training_framing(self.codec, self.camera)
        raw = {"chroma": chroma_key(frames)}
        learned = learned_masks(frames)
        if learned is None:
            raise SystemExit("the learned segmenter's models are not installed: the benchmark needs both real sets")
        raw["segmenter"] = learned
        self._mesh: dict[tuple[str, int], np.ndarray] = {}
        self._reference: np.ndarray | None = None
        self.real = {name: framing.normalise(m, found)[found] for name, (m, found) in raw.items()}

    def mesh_masks(self, phenotype: str, dilate_px: int) -> np.ndarray:
        """The swept plain sequences rendered as the Anny mesh (256 px), framed as real masks are (128 px)."""
        key = (phenotype, dilate_px)
        if key not in self._mesh:
            from mesh_body import MeshBody, load_anny
            body = MeshBody(self.motions[0].skeleton, load_anny(), phenotype)
            framing = training_framing(self.codec, self.camera)
            out = []
            for sp in sweep_views(self.base_specs, self.config, VIEWS)[: len(self.plain_specs)]:
                m = body.render(sp.motion, sp.azimuths(), Camera(image_size=(256, 256)))
                found = m.reshape(len(m), -1).any(1)
                out.append(framing.normalise(m, found)[found])
            masks = np.concatenate(out)
            if dilate_px:
                disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
                masks = np.stack([cv2.dilate(x.astype(np.uint8), disc) for x in masks]).astype(bool)
            self._mesh[key] = masks
        return self._mesh[key]

    def reference_masks(self) -> np.ndarray:
        """The reference set's training masks (rendered once)."""
        if self._reference is None:
            self._reference = self.render([])
        return self._reference

    def render(self, extra: list[SequenceSpec], camera: Camera | None = None, clothed_augment: bool = False,
               clothed_pose: bool = False) -> np.ndarray:
        """Training masks of the reference specs (optionally changed) plus ``extra`` specs, all swept."""
        base = list(self.base_specs)
        n = len(self.plain_specs)
        if clothed_augment:
            base[n:] = training_specs(replace(self.config, view_sweep=0.0, augment="real_masks"), self.motions,
                                      self.views)[n:]
        if clothed_pose:
            base[n:] = [replace(sp, motion=vary_pose(sp.motion, 100 + j)) for j, sp in enumerate(base[n:])]
        specs = sweep_views(base + extra, self.config, VIEWS)
        if camera is None:
            s = build_silhouette_set(specs, self.codec, camera=self.camera, use_cache=False, progress=False)
            return s.masks[~s.empty].numpy()
        # the extra copy seen by another camera: the reference part as always, the extra part by `camera`
        a = build_silhouette_set(specs[: len(base)], self.codec, camera=self.camera, use_cache=False,
                                 progress=False)
        b = build_silhouette_set(specs[len(base):], self.codec, camera=camera, use_cache=False, progress=False)
        return np.concatenate([a.masks[~a.empty].numpy(), b.masks[~b.empty].numpy()])


def lever_masks(setup: Setup, lever: str) -> np.ndarray:
    """The training masks of one lever (the descriptor and canonicalisation levers use the reference's)."""
    plain = setup.plain_specs
    if lever in ("reference", "oracle") or lever.startswith(("desc:", "canon:")):
        return setup.reference_masks()
    if lever in ("augment", "pose-clothed"):
        return setup.render([], clothed_augment=lever == "augment", clothed_pose=lever == "pose-clothed")
    if lever == "+clothed2":  # exactly what training_specs makes for appearance_copies=2
        specs = training_specs(replace(setup.config, appearance_copies=2), setup.motions, setup.views)
        s = build_silhouette_set(specs, setup.codec, camera=setup.camera, use_cache=False, progress=False)
        return s.masks[~s.empty].numpy()
    if lever.startswith("+build:"):
        shape, outfit = BUILDS[lever.split(":", 1)[1]]
        return setup.render([replace(sp, body_shape=shape, outfit=outfit) for sp in plain])
    if lever.startswith("+elevation:"):
        cam = replace(setup.camera, elevation_deg=float(lever.split(":", 1)[1]))
        return setup.render([replace(sp, outfit=CLOTHES) for sp in plain], camera=cam)
    if lever in MESH_LEVERS:
        reference = setup.reference_masks()
        plain_masks = reference[: len(reference) // 2]
        if lever == "+mesh":
            return np.concatenate([reference, setup.mesh_masks("male", 1), setup.mesh_masks("female", 1)])
        return np.concatenate([plain_masks, setup.mesh_masks("male", 0 if lever == "mesh-bare" else 1)])
    if lever == "+pose":
        return setup.render([replace(sp, motion=vary_pose(sp.motion, 1000 + j)) for j, sp in enumerate(plain)])
    raise ValueError(f"unknown lever {lever!r}; choose from {LEVERS}")


def measure(setup: Setup, lever: str, train_masks: np.ndarray) -> list[tuple[float, dict[str, float]]]:
    """(synthetic distance, {real set: distance}) for one lever, one pair per descriptor seed of :data:`SEEDS`."""
    kwargs = {}
    op = lever.split(":", 1)[1] if lever.startswith("canon:") else None
    if lever.startswith("desc:"):
        key, value = lever.split(":", 1)[1].split("=")
        kwargs[key] = int(value) if key in ("k", "n_neighbours") else float(value)

    def prep(m):
        return outlines(canonical(m, op) if op else m)

    p_train, v_train = prep(train_masks)
    test = prep(setup.test_masks)
    real = {name: prep(m) for name, m in setup.real.items()}
    out = []
    for seed in SEEDS:
        desc, _ = fit_descriptor(p_train, v_train, seed=seed, progress=False, **{"k": 100, **kwargs})
        with torch.no_grad():
            z_train = desc(p_train, v_train)
            syn = nn_median(desc(*test), z_train)
            real_z = {name: desc(*pv) for name, pv in real.items()}
            if lever == "oracle":
                other = {"chroma": "segmenter", "segmenter": "chroma"}
                dist = {name: nn_median(z, torch.cat([z_train, real_z[other[name]]])) for name, z in real_z.items()}
            else:
                dist = {name: nn_median(z, z_train) for name, z in real_z.items()}
        out.append((syn, dist))
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    xs = np.linspace(0.025, 0.06, 2)
    for ratio, style in ((1.0, ":"), (1.5, "--"), (2.0, "-.")):
        ax.plot(xs, ratio * xs, "k" + style, lw=0.8, label=f"ratio {ratio:g}")
    families = {"reference": ("C3", "s", "the reference: plain + 1 clothed copy"),
                "render": ("C0", "o", "an extra render copy (clothed2, builds, elevation)"),
                "pose": ("C1", "^", "pose variation"), "augment": ("C4", "v", "mask augmentation"),
                "desc": ("C7", "D", "descriptor settings (another z space)"),
                "canon": ("C5", "P", "masks canonicalised (another z space)"), "oracle": ("C2", "*", "oracle"),
                "mesh": ("C6", "X", "a realistic mesh body (MakeHuman, via anny)")}

    def family(lever: str) -> str:
        if lever.startswith(("+clothed2", "+build", "+elevation")):
            return "render"
        if "pose" in lever:
            return "pose"
        if "mesh" in lever:
            return "mesh"
        return lever.split(":")[0]

    seen = set()
    for row in rows:
        x = row["synthetic"]
        y = 0.5 * (row["chroma"] + row["segmenter"])
        fam = family(row["lever"])
        colour, marker, label = families[fam]
        ax.plot([x], [y], marker, color=colour, label=None if fam in seen else label)
        seen.add(fam)
        if fam != "render":
            ax.annotate(row["lever"].split(":")[-1], (x, y), fontsize=7, xytext=(4, -3), textcoords="offset points")
    ax.set_xlabel("synthetic test: median nearest-training-z distance")
    ax.set_ylabel("real frames (mean of chroma key and segmenter)")
    ax.set_title("issue 15 levers, reduced config (4 clips x 4 views, 2 descriptor seeds)", fontsize=10)
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levers", nargs="+", default=LEVERS, help=f"levers to measure (default: all of {LEVERS})")
    ap.add_argument("--plot", type=Path, default=None, help="write a synthetic-vs-real scatter here")
    args = ap.parse_args()
    for lever in args.levers:
        if lever not in LEVERS:
            ap.error(f"--levers: unknown lever {lever!r}; choose from {' '.join(LEVERS)}")
    levers = list(args.levers)
    if any(lever in MESH_LEVERS for lever in levers) and importlib.util.find_spec("anny") is None:
        print(f"skipping {', '.join(x for x in levers if x in MESH_LEVERS)}: they need 'anny' (pip install anny)")
        levers = [x for x in levers if x not in MESH_LEVERS]
    t0 = time.perf_counter()
    setup = Setup()
    rows = []
    for lever in tqdm(levers, desc="levers", unit="lever"):
        masks = lever_masks(setup, lever)
        runs = measure(setup, lever, masks)
        row = {"lever": lever, "masks": len(masks), "synthetic": float(np.mean([r[0] for r in runs]))}
        for name in setup.real:
            row[name] = float(np.mean([r[1][name] for r in runs]))
            row[name + "_ratio"] = float(np.mean([r[1][name] / r[0] for r in runs]))
        rows.append(row)
        tqdm.write(f"  {lever:22s} {row['masks']:5d} masks: synthetic {row['synthetic']:.4f}, "
                   + ", ".join(f"{n} {row[n]:.4f} ({row[n + '_ratio']:.2f}x)" for n in setup.real))
    ref = next((r for r in rows if r["lever"] == "reference"), None)
    print(f"\nmedian nearest-training-z distance, mean of descriptor seeds {SEEDS} ({len(TRAIN)} clips × {VIEWS} "
          f"views, {time.perf_counter() - t0:.0f} s); ratio = real / synthetic; Δ = real vs the reference set "
          "(the desc: and canon: levers measure in another z space: read their ratio, not their Δ):")
    print(f"{'lever':22s} {'masks':>6s} {'synthetic':>9s} {'chroma':>8s} {'ratio':>6s} {'Δ':>6s} "
          f"{'segmenter':>9s} {'ratio':>6s} {'Δ':>6s}")
    for r in rows:
        line = f"{r['lever']:22s} {r['masks']:6d} {r['synthetic']:9.4f}"
        for name, width in (("chroma", 8), ("segmenter", 9)):
            delta = f"{100 * (r[name] / ref[name] - 1):+5.0f}%" if ref else "  –"
            line += f" {r[name]:{width}.4f} {r[name + '_ratio']:5.2f}x {delta:>6s}"
        print(line)
    if args.plot is not None:
        plot(rows, args.plot)
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
