"""mesh_body.py: the mesh retargeting reproduces forward kinematics when the mesh is the skeleton,
and turns a limb the mesh holds differently onto the skeleton's rest direction. No anny needed."""
from __future__ import annotations

import mesh_body as mb
import numpy as np
import torch

from torchsil.render.camera import Camera


def skeleton_as_mesh(walk, arm_out: bool = False):
    """A 'mesh' whose bones are the skeleton's own joints: one vertex per pivot and per limb end, each bound
    wholly to the segment it ends (a limb end to its limb), plus the head top (to the neck)."""
    sk = walk.skeleton
    names = list(sk.joint_names)
    J = sk.num_joints
    rest = mb.Motion(sk, torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, J, 3, dtype=torch.float64), 1 / 30)
    joints = rest.joint_positions()[0].numpy()
    ends = dict(zip((names[j] for j in sorted(sk.end_sites)), rest.end_site_positions()[0].numpy()))
    labels, heads = ["root"], [joints[0]]
    for seg, bone in mb.PIVOT.items():
        labels.append(bone)
        heads.append(joints[names.index(seg)])
    for seg, (bone, ours) in mb.CHILD.items():
        if bone not in labels:
            labels.append(bone)
            heads.append(ends[ours[4:]] if ours.startswith("end:") else joints[names.index(ours)])
    heads = np.array(heads)
    if arm_out:  # the mesh holds its left arm straight out sideways (T-pose), same lengths
        sh = heads[labels.index("upperarm01.L")]
        upper = np.linalg.norm(joints[names.index("left_elbow")] - joints[names.index("left_shoulder")])
        fore = np.linalg.norm(ends["left_elbow"] - joints[names.index("left_elbow")])
        heads[labels.index("lowerarm01.L")] = sh + np.array([0.0, 0.0, -upper])
        heads[labels.index("wrist.L")] = sh + np.array([0.0, 0.0, -upper - fore])
    vertices = list(heads) + [ends["neck"]]
    owner = [mb.segment_of(b) for b in labels] + ["neck"]
    for seg, (bone, _) in mb.CHILD.items():  # a limb's far end moves with the limb, not with its own segment
        owner[labels.index(bone)] = seg
    idx = np.array([[labels.index(mb.PIVOT.get(o, "root"))] + [0] * 8 for o in owner], dtype=np.int16)
    w = np.zeros((len(vertices), 9), np.float32)
    w[:, 0] = 1.0
    data = {"bone_labels": np.array(labels), "faces": np.array([[0, 1, 2]], np.int32),
            "vertex_bone_indices": idx, "vertex_bone_weights": w,
            "test_vertices": np.array(vertices, np.float32), "test_heads": heads.astype(np.float32)}
    return data, labels, joints, ends


def test_the_skeleton_as_its_own_mesh_follows_forward_kinematics(walk):
    data, labels, _, _ = skeleton_as_mesh(walk)
    body = mb.MeshBody(walk.skeleton, data, "test", to_skeleton_axes=np.eye(3))
    vertices, root = body.pose(walk)
    names = list(walk.skeleton.joint_names)
    fk = walk.joint_positions()
    ends = walk.end_site_positions()
    end_of = dict(zip((names[j] for j in sorted(walk.skeleton.end_sites)), range(len(walk.skeleton.end_sites))))
    torch.testing.assert_close(root, fk[:, 0], atol=1e-9, rtol=0)
    for seg, bone in mb.PIVOT.items():
        torch.testing.assert_close(vertices[:, labels.index(bone)], fk[:, names.index(seg)], atol=2e-6, rtol=0)
    for seg, (bone, ours) in mb.CHILD.items():
        want = ends[:, end_of[ours[4:]]] if ours.startswith("end:") else fk[:, names.index(ours)]
        torch.testing.assert_close(vertices[:, labels.index(bone)], want, atol=2e-6, rtol=0)
    torch.testing.assert_close(vertices[:, -1], ends[:, end_of["neck"]], atol=2e-6, rtol=0)  # the head top


def test_a_limb_held_otherwise_is_swung_onto_the_skeleton_rest_direction(walk):
    data, labels, joints, ends = skeleton_as_mesh(walk, arm_out=True)
    body = mb.MeshBody(walk.skeleton, data, "test", to_skeleton_axes=np.eye(3))
    sk = walk.skeleton
    rest = mb.Motion(sk, torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, sk.num_joints, 3, dtype=torch.float64),
                     1 / 30)
    vertices, _ = body.pose(rest)
    names = list(sk.joint_names)
    torch.testing.assert_close(vertices[0, labels.index("lowerarm01.L")],
                               torch.tensor(joints[names.index("left_elbow")]), atol=1e-6, rtol=0)
    torch.testing.assert_close(vertices[0, labels.index("wrist.L")], torch.tensor(ends["left_elbow"]),
                               atol=1e-6, rtol=0)


def test_swing_is_the_smallest_rotation():
    g = np.random.default_rng(0)
    for _ in range(20):
        a, b = g.normal(size=3), g.normal(size=3)
        R = mb.swing(a, b)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
        axis = np.cross(a, b)
        np.testing.assert_allclose(R @ axis, axis, atol=1e-12)  # about the axis normal to both


def test_render_fills_the_projected_triangles(walk):
    data, labels, joints, ends = skeleton_as_mesh(walk)
    i = [labels.index("neck01"), labels.index("foot.R"), labels.index("foot.L")]
    data["faces"] = np.array([i], np.int32)  # one big triangle: neck and both ankles
    body = mb.MeshBody(walk.skeleton, data, "test", to_skeleton_axes=np.eye(3))
    masks = body.render(walk, 0.0, Camera(image_size=(64, 64)))
    assert masks.shape == (walk.num_frames, 64, 64) and masks.dtype == bool
    assert masks.reshape(len(masks), -1).sum(1).min() > 20
