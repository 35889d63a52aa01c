"""kornia.geometry.conversions held to torchsil.mocap.rotations (the measured basis of ARCHITECTURE.md, "kornia").

torchsil keeps its own rotation code (kornia is as correct but not as fast at the package's sizes:
studies/kornia/bench_kornia.py); these tests pin down what was measured, so a kornia upgrade that changes a
convention shows here: both use (w, x, y, z); kornia's quaternion sign is not canonicalised to w >= 0; its Euler
angles are one order only (ZYX as roll, pitch, yaw), where BVH needs six orders and 1- and 2-channel joints.
"""
from __future__ import annotations

import math

import pytest
import torch

kornia_conversions = pytest.importorskip("kornia.geometry.conversions")

from torchsil.mocap.rotations import (axis_angle_to_matrix, euler_to_matrix, matrix_to_axis_angle,  # noqa: E402
                                      matrix_to_euler, matrix_to_quat, quat_to_matrix)


def _canon(q: torch.Tensor) -> torch.Tensor:
    return torch.where(q[..., :1] < 0, -q, q)


def _edge_rotation_vectors(dtype=torch.float64, device="cpu") -> torch.Tensor:
    """Identity, 180° about the axes and random axes, just below 180°, tiny angles, and random rotations."""
    g = torch.Generator().manual_seed(0)
    ax = torch.randn(16, 3, generator=g, dtype=torch.float64)
    ax = ax / ax.norm(dim=-1, keepdim=True)
    eye = torch.eye(3, dtype=torch.float64)
    v = torch.cat([torch.zeros(1, 3, dtype=torch.float64), eye * math.pi, -eye * math.pi, ax * math.pi,
                   ax * (math.pi - 1e-7), ax * 1e-9, ax * 1e-4, ax * torch.rand(16, 1, generator=g) * math.pi])
    return v.to(device=device, dtype=dtype)


class TestAgainstTorchsil:
    def test_quat_to_matrix(self, device, dtype):
        q = matrix_to_quat(axis_angle_to_matrix(_edge_rotation_vectors(dtype, device)))
        got = kornia_conversions.quaternion_to_rotation_matrix(q)
        assert got.dtype == dtype and got.device == q.device
        torch.testing.assert_close(got, quat_to_matrix(q), atol=1e-12 if dtype == torch.float64 else 1e-6, rtol=0)

    def test_matrix_to_quat_same_rotation(self, device, dtype):
        M = axis_angle_to_matrix(_edge_rotation_vectors(dtype, device))
        ours, theirs = matrix_to_quat(M), kornia_conversions.rotation_matrix_to_quaternion(M)
        assert theirs.dtype == dtype and theirs.device == M.device
        tol = 1e-12 if dtype == torch.float64 else 1e-6
        same = torch.minimum((ours - theirs).abs().amax(-1), (ours + theirs).abs().amax(-1))  # q and -q: one rotation
        assert float(same.max()) < tol
        # equal after the sign rule, also at 180° (w = 0), where both keep the dominant component positive
        torch.testing.assert_close(_canon(theirs), ours, atol=tol, rtol=0)

    def test_kornia_sign_not_canonical(self):
        # kornia's documented example: 170° about (1, 2, -3)/sqrt(14) comes back with w < 0; torchsil's with w >= 0
        v = torch.tensor([1.0, 2.0, -3.0], dtype=torch.float64) / math.sqrt(14) * math.radians(170)
        M = axis_angle_to_matrix(v)
        assert float(kornia_conversions.rotation_matrix_to_quaternion(M)[0]) < 0 <= float(matrix_to_quat(M)[0])

    def test_axis_angle(self, device):
        v = _edge_rotation_vectors(torch.float64, device)
        M = axis_angle_to_matrix(v)
        torch.testing.assert_close(kornia_conversions.axis_angle_to_rotation_matrix(v), M, atol=1e-12, rtol=0)
        back = kornia_conversions.rotation_matrix_to_axis_angle(M)
        ours = matrix_to_axis_angle(M)
        # at exactly 180° v and -v are the same rotation: compare the rotations there, the vectors elsewhere
        half_turn = ours.norm(dim=-1) > math.pi - 1e-6
        torch.testing.assert_close(back[~half_turn], ours[~half_turn], atol=1e-12, rtol=0)
        torch.testing.assert_close(axis_angle_to_matrix(back[half_turn]), M[half_turn], atol=1e-12, rtol=0)

    def test_batch_shapes(self):
        v = _edge_rotation_vectors()[:24].reshape(2, 3, 4, 3)
        M = axis_angle_to_matrix(v)
        assert kornia_conversions.rotation_matrix_to_quaternion(M).shape == matrix_to_quat(M).shape == (2, 3, 4, 4)
        assert kornia_conversions.axis_angle_to_rotation_matrix(v[0, 0, 0]).shape == (3, 3)

    def test_gradcheck(self):
        v = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(kornia_conversions.axis_angle_to_rotation_matrix, (v,))
        j_ours = torch.autograd.functional.jacobian(axis_angle_to_matrix, torch.zeros(3, dtype=torch.float64))
        j_k = torch.autograd.functional.jacobian(kornia_conversions.axis_angle_to_rotation_matrix,
                                                 torch.zeros(3, dtype=torch.float64))
        torch.testing.assert_close(j_k, j_ours)  # at the identity too (the small-angle branch)

    def test_euler_one_order_only(self):
        # kornia's euler_from_quaternion is ZYX (yaw, pitch, roll = outermost first); it agrees with
        # matrix_to_euler(., "ZYX") including gimbal lock, but has no other order: BVH files use all six
        a = torch.tensor([[30.0, 90.0, -20.0], [30.0, -90.0, 10.0], [10.0, 20.0, 30.0], [170.0, 89.9999, -170.0]],
                         dtype=torch.float64)
        M = euler_to_matrix(a, "ZYX")
        roll, pitch, yaw = kornia_conversions.euler_from_quaternion(*matrix_to_quat(M).unbind(-1))
        got = torch.rad2deg(torch.stack((yaw, pitch, roll), dim=-1))
        torch.testing.assert_close(euler_to_matrix(got, "ZYX"), M, atol=1e-9, rtol=0)
        torch.testing.assert_close(got[:3], matrix_to_euler(M, "ZYX")[:3], atol=1e-9, rtol=0)
