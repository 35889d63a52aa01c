"""A realistic body for the gap benchmark: Anny's MakeHuman mesh, posed by a torchsil Motion and rasterised.

`anny <https://pypi.org/project/anny/>`_ (NAVER, Apache-2.0 code) ships MakeHuman's body mesh and rig
(CC0) inside its wheel. :func:`load_anny` reads the rest mesh (13,718 vertices, 27,420 triangles), the 104-bone
rig's rest bone heads and the skinning weights for a few phenotypes. Nothing downloads: ``pip install anny``
(benchmark-only; torchsil does not depend on it). The first call takes about 90 s (anny builds its blend
shapes); the result is cached as ``.npz`` under ``~/.cache/torchsil``.
``python studies/appearance_tradeoff/mesh_body.py`` draws
``docs/mesh_body.png`` (:func:`picture`).

:class:`MeshBody` retargets a motion onto the mesh by *segments*: each of the motion's 13 DeepMimic-style
joints (root, chest, neck, hips, knees, ankles, shoulders, elbows) drives the mesh bones that belong to it
(:func:`segment_of`). Segment k has a pivot P_k on the mesh (a bone head: :data:`PIVOT`) and a rest swing S_k
that turns the mesh's rest limb direction (pivot → the next pivot, :data:`CHILD`) onto the skeleton's (joint →
child joint or end site); the trunk and the neck keep S = I. With R_k(t) the joint's world rotation (forward
kinematics; identity at the skeleton's rest pose), the segment's transform is M_k = R_k S_k and its pivot
moves by the mesh's own proportions: p_root = the motion's root, p_k = p_parent + M_parent (P_k − P_parent).
A vertex goes to Σ_k W_vk (M_k (v − P_k) + p_k), W the skinning weights summed per segment (linear blend
skinning). The mesh is turned into the skeleton's axes (:data:`ANNY_TO_DEEPMIMIC`), its hips' midpoint put
at the root and scaled to the skeleton's stature. Hands and feet follow the forearm and the ankle; the
twist about a limb's own axis comes from the joint rotation, as for the capsule body.

Masks come from ``cv2.fillPoly`` of every projected triangle (:func:`torchsil.render.camera.project`, 1/16 px
precision), closed with a 3 × 3 square to seal the hairline cracks between triangles.
"""
from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from torchsil.mocap.motion import Motion
from torchsil.render.camera import Camera, project

#: Anny's axes (z up, +x its left, −y forward) into the DeepMimic skeleton's (y up, −z left, +x forward)
ANNY_TO_DEEPMIMIC = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
#: the skeleton joints that drive the mesh, parents before children
SEGMENTS = ("root", "chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
            "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow")
#: each segment's pivot on the mesh (an Anny bone head; the root's is the hips' midpoint)
PIVOT = {"chest": "spine03", "neck": "neck01", "right_hip": "upperleg01.R", "right_knee": "lowerleg01.R",
         "right_ankle": "foot.R", "right_shoulder": "upperarm01.R", "right_elbow": "lowerarm01.R",
         "left_hip": "upperleg01.L", "left_knee": "lowerleg01.L", "left_ankle": "foot.L",
         "left_shoulder": "upperarm01.L", "left_elbow": "lowerarm01.L"}
#: each limb segment's far end: (the mesh's bone head, the skeleton's joint or ``end:JOINT`` end site)
CHILD = {f"{s}_{a}": (f"{b}.{s[0].upper()}", c.replace("S", s)) for s in ("right", "left") for a, b, c in (
    ("hip", "lowerleg01", "S_knee"), ("knee", "foot", "S_ankle"), ("ankle", "toe3-1", "end:S_ankle"),
    ("shoulder", "lowerarm01", "S_elbow"), ("elbow", "wrist", "end:S_elbow"))}
#: phenotypes :func:`load_anny` exports (anny's 0-1 parameters; the rest at 0.5)
PHENOTYPES = {"male": {"gender": 1.0}, "female": {"gender": 0.0}}


def segment_of(label: str) -> str:
    """The segment (a :data:`SEGMENTS` joint) that moves Anny bone ``label``."""
    side = "left" if label.endswith(".L") else "right"
    if label in ("root", "pelvis.L", "pelvis.R", "spine05", "spine04"):
        return "root"
    if label in ("spine03", "spine02", "spine01") or label.startswith(("clavicle", "shoulder01")):
        return "chest"
    for prefixes, joint in ((("upperleg",), "hip"), (("lowerleg",), "knee"), (("foot", "toe"), "ankle"),
                            (("upperarm",), "shoulder"), (("lowerarm", "wrist", "finger", "metacarpal"), "elbow")):
        if label.startswith(prefixes):
            return f"{side}_{joint}"
    return "neck"  # neck, head, eyes, jaw


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction ``a`` to direction ``b`` (Rodrigues; a ≠ −b)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def load_anny(cache: Path | None = None) -> dict[str, np.ndarray]:
    """Anny's mesh, rig and skinning for :data:`PHENOTYPES`: ``faces [F, 3]``, ``bone_labels [B]``,
    ``vertex_bone_indices`` / ``vertex_bone_weights [V, 9]`` and per phenotype ``NAME_vertices [V, 3]`` and
    ``NAME_heads [B, 3]`` (rest pose, Anny's axes, metres). Cached under ``cache`` (``~/.cache/torchsil``).

    Raises:
        SystemExit: anny is not installed.
    """
    try:
        import anny
    except ImportError:
        raise SystemExit("the mesh levers need the 'anny' package (MakeHuman's CC0 body): pip install anny")
    version = getattr(anny, "__version__", "unknown")
    path = (cache or Path.home() / ".cache" / "torchsil") / f"anny_{version}_{'_'.join(PHENOTYPES)}.npz"
    if path.is_file():
        return dict(np.load(path))
    model = anny.Anny()
    faces = model.faces if model.faces.shape[-1] == 3 else model.get_triangular_faces()
    out = {"faces": faces.numpy().astype(np.int32), "bone_labels": np.array(list(model.bone_labels)),
           "vertex_bone_indices": model.vertex_bone_indices.numpy().astype(np.int16),
           "vertex_bone_weights": model.vertex_bone_weights.numpy().astype(np.float32)}
    for name, changes in PHENOTYPES.items():
        kwargs = {k: 0.5 for k in ("gender", "age", "muscle", "weight", "height", "proportions")} | changes
        with torch.no_grad():
            rest = model(phenotype_kwargs=kwargs)
        out[f"{name}_vertices"] = rest["rest_vertices"][0].numpy().astype(np.float32)
        out[f"{name}_heads"] = rest["rest_bone_heads"][0].numpy().astype(np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **out)
    print(f"anny {version}: mesh and rig cached in {path}", file=sys.stderr)
    return out


class MeshBody:
    """One phenotype of a rigged mesh, retargeted onto ``skeleton`` (a DeepMimic-style humanoid).

    Args:
        skeleton: the motions' skeleton; it must have the :data:`SEGMENTS` joints and end sites on the ankles
            and elbows.
        data: :func:`load_anny`'s arrays (or any mesh in the same layout, axes and bone names).
        phenotype: which ``NAME_vertices`` / ``NAME_heads`` to use.
        to_skeleton_axes: the rotation from the mesh's axes into the skeleton's.
    """

    def __init__(self, skeleton, data: dict, phenotype: str = "male",
                 to_skeleton_axes: np.ndarray = ANNY_TO_DEEPMIMIC) -> None:
        if skeleton.up != "y":
            raise ValueError(f"'skeleton' must be y-up (a DeepMimic humanoid), got up = {skeleton.up!r}")
        names = list(skeleton.joint_names)
        missing = [s for s in SEGMENTS if s not in names]
        if missing:
            raise ValueError(f"'skeleton' must have the joints {SEGMENTS}, missing {missing}")
        labels = [str(x) for x in data["bone_labels"]]
        self.joints = torch.tensor([names.index(s) for s in SEGMENTS])
        self.parents = [-1 if s == "root" else SEGMENTS.index(names[skeleton.parents[names.index(s)]])
                        for s in SEGMENTS]
        J = skeleton.num_joints
        rest = Motion(skeleton, torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, J, 3, dtype=torch.float64),
                      1.0 / 30.0)
        joints = rest.joint_positions()[0].numpy()
        ends = dict(zip((names[j] for j in sorted(skeleton.end_sites)), rest.end_site_positions()[0].numpy()))

        def ours(key: str) -> np.ndarray:
            return ends[key[4:]] if key.startswith("end:") else joints[names.index(key)]

        everything = np.concatenate([joints, np.stack(list(ends.values()))]) if ends else joints
        self.stature = float(np.ptp(everything[:, 1]))
        V = data[f"{phenotype}_vertices"].astype(np.float64) @ to_skeleton_axes.T
        H = data[f"{phenotype}_heads"].astype(np.float64) @ to_skeleton_axes.T
        hips = 0.5 * (H[labels.index(PIVOT["left_hip"])] + H[labels.index(PIVOT["right_hip"])])
        scale = self.stature / float(np.ptp(V[:, 1]))
        V, H = (V - hips) * scale, (H - hips) * scale
        P = np.stack([np.zeros(3) if s == "root" else H[labels.index(PIVOT[s])] for s in SEGMENTS])
        S = np.stack([swing(H[labels.index(CHILD[s][0])] - P[k], ours(CHILD[s][1]) - ours(s)) if s in CHILD
                      else np.eye(3) for k, s in enumerate(SEGMENTS)])
        seg = np.array([SEGMENTS.index(segment_of(label)) for label in labels])
        bi = data["vertex_bone_indices"].astype(np.int64)
        bw = data["vertex_bone_weights"].astype(np.float64)
        W = np.zeros((len(V), len(SEGMENTS)))
        np.add.at(W, (np.repeat(np.arange(len(V)), bi.shape[1]), seg[bi.reshape(-1)]), bw.reshape(-1))
        self.vertices = torch.tensor(V)
        self.faces = np.asarray(data["faces"], dtype=np.int64)
        self.pivots, self.swings = torch.tensor(P), torch.tensor(S)
        self.weights = torch.tensor(W / W.sum(1, keepdims=True))

    def pose(self, motion: Motion) -> tuple[torch.Tensor, torch.Tensor]:
        """Posed vertices ``[T, V, 3]`` and the root ``[T, 3]`` (the skeleton's world units)."""
        R, p = motion.global_transforms()
        R = R[:, self.joints].to(torch.float64)
        T, K = R.shape[0], len(SEGMENTS)
        M = R @ self.swings  # [T, K, 3, 3]
        pivots = []
        for k in range(K):
            q = self.parents[k]
            pivots.append(p[:, self.joints[0]].to(torch.float64) if q < 0
                          else pivots[q] + M[:, q] @ (self.pivots[k] - self.pivots[q]))
        c = torch.stack(pivots, 1) - (M @ self.pivots[:, :, None]).squeeze(-1)  # [T, K, 3]
        blend = torch.einsum("vk,tkc->tvc", self.weights, torch.cat([M, c[..., None]], -1).reshape(T, K, 12))
        blend = blend.reshape(T, -1, 3, 4)
        return (blend[..., :3] @ self.vertices[None, :, :, None]).squeeze(-1) + blend[..., 3], pivots[0]

    def render(self, motion: Motion, azimuth_deg, camera: Camera, chunk: int = 64) -> np.ndarray:
        """Bool masks ``[T, H, W]`` of the posed mesh, the camera aimed at the root (per-frame azimuths)."""
        az = torch.as_tensor(azimuth_deg, dtype=torch.float64).expand(motion.num_frames)
        H, W = camera.image_size
        out = []
        for i in range(0, motion.num_frames, chunk):
            sub = motion._replace(motion.root_positions[i:i + chunk], motion.euler_deg[i:i + chunk])
            vertices, root = self.pose(sub)
            uv, _ = project(vertices, root, az[i:i + chunk], camera, "y", self.stature)
            for frame in uv.numpy():
                img = np.zeros((H, W), np.uint8)
                cv2.fillPoly(img, list(np.round(frame[self.faces] * 16).astype(np.int32)), 1, lineType=cv2.LINE_8,
                             shift=4)
                out.append(cv2.morphologyEx(img, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool))
        return np.stack(out)


def picture(path: Path) -> None:
    """Six frames of the DeepMimic walk seen side-on: the capsule body bare and clothed (the default training
    renders) above Anny's male and female meshes (rendered at 256 px, area-downsampled to 128)."""
    from dataclasses import replace

    from torchsil.mocap.pose import PoseCodec
    from torchsil.mocap.sources import load_motion
    from torchsil.render.dataset import SequenceSpec, build_silhouette_set
    from torchsil.render.variation import Outfit
    from torchsil.training.domain_gap import CLOTHED_SHOES

    walk = load_motion("humanoid3d_walk", fps=30.0)
    codec = PoseCodec.from_motions([walk])
    camera = Camera(image_size=(128, 128))
    frames = range(0, 36, 6)
    rows = []
    for outfit in (Outfit(), Outfit(ease=0.015, shoes=CLOTHED_SHOES)):
        s = build_silhouette_set([replace(SequenceSpec(walk, 0.0), outfit=outfit)], codec, camera=camera,
                                 use_cache=False, progress=False)
        rows.append([s.masks[i].numpy() for i in frames])
    data = load_anny()
    for phenotype in PHENOTYPES:
        masks = MeshBody(walk.skeleton, data, phenotype).render(walk, 0.0, Camera(image_size=(256, 256)))
        rows.append([cv2.resize(masks[i].astype(np.float32), (128, 128), interpolation=cv2.INTER_AREA) > 0.5
                     for i in frames])
    img = np.concatenate([np.concatenate([np.pad(m, 1, constant_values=1) for m in r], 1) for r in rows], 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), (img * 255).astype(np.uint8))
    print(f"wrote {path}")


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="draw the capsule bodies beside Anny's meshes (needs pip install anny)")
    ap.add_argument("--picture", type=Path, default=Path("docs/mesh_body.png"))
    picture(ap.parse_args().picture)
