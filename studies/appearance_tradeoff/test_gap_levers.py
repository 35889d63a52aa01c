"""gap_levers.py's pose variation: identity at scale 1, exact scaling of each joint's deviation."""
from __future__ import annotations

import gap_levers as levers
import torch

from torchsil.mocap.rotations import matrix_to_axis_angle


NO_OFFSET = {"arm": 0.0, "leg": 0.0, "spine": 0.0}


def test_scale_one_without_offsets_is_the_identity(walk):
    same = levers.vary_pose(walk, 3, arm=(1.0, 1.0), leg=(1.0, 1.0), spine=(1.0, 1.0), offset_deg=NO_OFFSET,
                            elbow_bend_deg=(0.0, 0.0))
    torch.testing.assert_close(same.joint_positions(), walk.joint_positions(), atol=1e-9, rtol=0)


def test_each_joint_deviation_from_its_mean_is_scaled(walk):
    s = 1.7
    out = levers.vary_pose(walk, 0, arm=(s, s), leg=(1.0, 1.0), spine=(1.0, 1.0), offset_deg=NO_OFFSET,
                           elbow_bend_deg=(0.0, 0.0))
    names = walk.skeleton.joint_names
    R0, R1 = walk.local_rotations(), out.local_rotations()
    for j in (names.index("right_shoulder"), names.index("left_shoulder")):
        M = levers._chordal_mean(R0[:, j])
        before = matrix_to_axis_angle(M.T @ R0[:, j])
        after = matrix_to_axis_angle(M.T @ R1[:, j])
        torch.testing.assert_close(after, s * before, atol=1e-7, rtol=0)
    for j in (names.index("right_elbow"), names.index("left_elbow")):  # 1-channel: the angle about its mean
        a = walk.euler_deg[:, j, 0]
        torch.testing.assert_close(out.euler_deg[:, j, 0], (a.mean() + s * (a - a.mean())).clamp(0.0, 150.0))
    for j in (names.index("root"), names.index("right_knee"), names.index("left_hip")):
        torch.testing.assert_close(out.euler_deg[:, j], walk.euler_deg[:, j], atol=1e-9, rtol=0)
    torch.testing.assert_close(out.root_positions, walk.root_positions)


def test_defaults_are_seeded_and_keep_joint_sides(walk):
    a, b, c = (levers.vary_pose(walk, seed) for seed in (5, 5, 6))
    torch.testing.assert_close(a.euler_deg, b.euler_deg, atol=0, rtol=0)
    assert not torch.allclose(a.euler_deg, c.euler_deg)
    names = walk.skeleton.joint_names
    for side in ("right", "left"):
        assert bool((a.euler_deg[:, names.index(f"{side}_elbow"), 0] >= 0).all())
        assert bool((a.euler_deg[:, names.index(f"{side}_knee"), 0] <= 0).all())
    torch.testing.assert_close(a.euler_deg[:, names.index("root")], walk.euler_deg[:, names.index("root")])
