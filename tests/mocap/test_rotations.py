"""Rotation maths against slow references built from elementary rotations, one sample at a time."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from torchsil.mocap.rotations import (TAIT_BRYAN_ORDERS, axis_angle_to_matrix, euler_to_matrix, heading_tilt,
                                matrix_to_axis_angle, matrix_to_euler, matrix_to_euler_continuous,
                                matrix_to_quat, quat_multiply, quat_slerp, quat_to_matrix, rotation_about,
                                unwrap_degrees)

ALL_ORDERS = [""] + ["".join(p) for n in (1, 2) for p in itertools.product("XYZ", repeat=n)] + list(TAIT_BRYAN_ORDERS)


def _tol(dtype: torch.dtype) -> float:
    return 1e-10 if dtype == torch.float64 else 2e-5


def _ref_elementary(axis: str, deg: float) -> np.ndarray:
    """Textbook right-handed rotation about one axis (column vectors)."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _ref_euler(angles: list[float], order: str) -> np.ndarray:
    R = np.eye(3)
    for a, letter in zip(angles, order):
        R = R @ _ref_elementary(letter, a)
    return R


def _random_angles(n: int, k: int, dtype, device, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return ((torch.rand(n, k, generator=g, dtype=torch.float64) - 0.5) * 720.0).to(device=device, dtype=dtype)


class TestEulerToMatrix:
    @pytest.mark.parametrize("order", ALL_ORDERS)
    def test_against_loop(self, order, device, dtype):
        a = _random_angles(16, len(order), dtype, device)
        R = euler_to_matrix(a, order)
        assert R.shape == (16, 3, 3) and R.dtype == dtype and R.device.type == device.type
        ref = np.stack([_ref_euler(row, order) for row in a.double().cpu().tolist()])
        np.testing.assert_allclose(R.double().cpu().numpy(), ref, atol=_tol(dtype))

    def test_bvh_convention(self):
        # the brief's example: for "ZXY", v_parent = Rz(a0) @ Rx(a1) @ Ry(a2) @ v_child
        a = torch.tensor([30.0, 40.0, 50.0], dtype=torch.float64)
        want = (rotation_about("z", a[0]) @ rotation_about("x", a[1]) @ rotation_about("y", a[2]))
        torch.testing.assert_close(euler_to_matrix(a, "ZXY"), want)

    def test_padded_input(self):
        a = torch.tensor([[25.0, 0.0, 0.0]], dtype=torch.float64)
        torch.testing.assert_close(euler_to_matrix(a, "X"), euler_to_matrix(a[:, :1], "X"))
        torch.testing.assert_close(euler_to_matrix(a, ""), torch.eye(3, dtype=torch.float64)[None])

    def test_gradcheck(self):
        a = torch.tensor([[10.0, -35.0, 70.0], [120.0, 5.0, -80.0]], dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda x: euler_to_matrix(x, "ZXY"), (a,))

    def test_exception(self):
        with pytest.raises(ValueError, match="order"):
            euler_to_matrix(torch.zeros(3), "ZXW")
        with pytest.raises(ValueError, match="angles_deg"):
            euler_to_matrix(torch.zeros(2), "ZXY")
        with pytest.raises(TypeError, match="angles_deg"):
            euler_to_matrix(torch.zeros(3, dtype=torch.int64), "ZXY")
        with pytest.raises(TypeError, match="order"):
            euler_to_matrix(torch.zeros(3), 3)


class TestMatrixToEuler:
    @pytest.mark.parametrize("order", TAIT_BRYAN_ORDERS)
    def test_round_trip(self, order, device, dtype):
        a = _random_angles(64, 3, dtype, device, seed=1)
        a[:, 1] = a[:, 1] / 4.0  # middle angle in (-90, 90): the principal solution is unique
        b = matrix_to_euler(euler_to_matrix(a, order), order)
        wrapped = torch.remainder(a + 180.0, 360.0) - 180.0
        diff = torch.remainder(b - wrapped + 180.0, 360.0) - 180.0
        assert diff.abs().max() < (1e-8 if dtype == torch.float64 else 5e-3)
        assert b[:, 1].abs().max() <= 90.0 and b.abs().max() <= 180.0

    @pytest.mark.parametrize("order", TAIT_BRYAN_ORDERS)
    def test_any_matrix_reproduced(self, order, device, dtype):
        # whatever the branch, the angles must give back the matrix; also exactly at gimbal lock
        a = _random_angles(64, 3, dtype, device, seed=2)
        a[:8, 1] = 90.0
        a[8:16, 1] = -90.0
        R = euler_to_matrix(a, order)
        torch.testing.assert_close(euler_to_matrix(matrix_to_euler(R, order), order), R,
                                   atol=_tol(dtype) * 10, rtol=0)

    def test_exception(self):
        with pytest.raises(ValueError, match="order"):
            matrix_to_euler(torch.eye(3), "ZXZ")
        with pytest.raises(ValueError, match="'R'"):
            matrix_to_euler(torch.eye(4), "ZXY")


class TestContinuity:
    def test_unwrap_matches_numpy(self, device, dtype):
        g = np.random.default_rng(0)
        a = np.cumsum(g.uniform(-170, 170, size=(50, 4)), axis=0)
        wrapped = (a + 180.0) % 360.0 - 180.0
        got = unwrap_degrees(torch.tensor(wrapped, device=device, dtype=dtype), dim=0)
        ref = np.unwrap(wrapped, period=360.0, axis=0)
        np.testing.assert_allclose(got.double().cpu().numpy(), ref, atol=1e-9 if dtype == torch.float64 else 1e-3)

    def test_unwrap_other_dim(self):
        a = torch.tensor([[170.0, -170.0, -150.0]], dtype=torch.float64)
        torch.testing.assert_close(unwrap_degrees(a, dim=1), torch.tensor([[170.0, 190.0, 210.0]], dtype=torch.float64))

    @pytest.mark.parametrize("order", TAIT_BRYAN_ORDERS)
    def test_recovers_smooth_trajectory(self, order, device, dtype):
        # a smooth path that leaves (-180, 180] and crosses the middle angle's +-90 limit onto the second branch
        t = torch.linspace(0.0, 1.0, 60, dtype=torch.float64)
        truth = torch.stack((400.0 * t - 20.0, 130.0 * torch.sin(2.5 * t), -250.0 * t + 30.0), dim=-1)
        truth = truth.to(device=device, dtype=dtype)
        R = euler_to_matrix(truth, order)
        got = matrix_to_euler_continuous(R, order, reference_deg=truth[0])
        assert (got - truth).abs().max() < (1e-7 if dtype == torch.float64 else 0.05)
        # without a reference, frame 0 is principal and the rest follows continuously
        free = matrix_to_euler_continuous(R, order)
        assert (free[1:] - free[:-1]).abs().max() < 15.0
        torch.testing.assert_close(euler_to_matrix(free, order), R, atol=_tol(dtype) * 10, rtol=0)

    def test_slow_reference(self):
        # the loop reference: at each frame try both solutions and all +-360 shifts explicitly
        order = "ZYX"
        g = torch.Generator().manual_seed(3)
        steps = (torch.rand(40, 3, generator=g, dtype=torch.float64) - 0.5) * 40.0
        R = euler_to_matrix(torch.cumsum(steps, 0), order)
        got = matrix_to_euler_continuous(R, order)
        prev = None
        for t in range(R.shape[0]):
            a, b, c = matrix_to_euler(R[t], order).tolist()
            if prev is None:
                best = [a, b, c]
            else:
                solutions = ((a, b, c), (a + 180, 180 - b, c + 180))
                shifts = list(itertools.product(range(-3, 4), repeat=3))
                cands = [[s0 + 360 * i, s1 + 360 * j, s2 + 360 * k] for s0, s1, s2 in solutions for i, j, k in shifts]
                best = min(cands, key=lambda v: sum((x - y) ** 2 for x, y in zip(v, prev)))
            assert got[t].tolist() == pytest.approx(best, abs=1e-8)
            prev = best

    def test_exception(self):
        with pytest.raises(ValueError, match="reference_deg"):
            matrix_to_euler_continuous(torch.eye(3).expand(4, 2, 3, 3), "XYZ", reference_deg=torch.zeros(3))


class TestQuaternions:
    def test_matrix_round_trip(self, device, dtype):
        a = _random_angles(200, 3, torch.float64, device, seed=4)
        R = euler_to_matrix(a, "YXZ").to(dtype)
        q = matrix_to_quat(R)
        assert (q[:, 0] >= 0).all()
        torch.testing.assert_close(quat_to_matrix(q), R, atol=_tol(dtype) * 10, rtol=0)
        # 180 degree turns (w = 0) are the hard case for a naive conversion
        for axis in "xyz":
            R180 = rotation_about(axis, torch.tensor(180.0, dtype=dtype, device=device))
            torch.testing.assert_close(quat_to_matrix(matrix_to_quat(R180)), R180, atol=_tol(dtype) * 10, rtol=0)

    def test_multiply_composes(self, device):
        a = _random_angles(20, 3, torch.float64, device, seed=5)
        b = _random_angles(20, 3, torch.float64, device, seed=6)
        Ra, Rb = euler_to_matrix(a, "XYZ"), euler_to_matrix(b, "ZXY")
        q = quat_multiply(matrix_to_quat(Ra), matrix_to_quat(Rb))
        torch.testing.assert_close(quat_to_matrix(q), Ra @ Rb)

    def test_slerp_midpoint(self, device, dtype):
        axis = torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64)
        axis = axis / axis.norm()
        R0 = euler_to_matrix(torch.tensor([20.0, -10.0, 5.0], dtype=torch.float64), "ZYX")
        step = axis_angle_to_matrix(axis * math.radians(100.0))
        q0, q1 = matrix_to_quat(R0), matrix_to_quat(step @ R0)
        for t in (0.0, 0.25, 0.5, 1.0):
            q = quat_slerp(q0.to(device, dtype), (-q1).to(device, dtype), t)  # sign of q1 must not matter
            want = axis_angle_to_matrix(axis * math.radians(100.0 * t)) @ R0
            torch.testing.assert_close(quat_to_matrix(q).double().cpu(), want, atol=_tol(dtype) * 10, rtol=0)

    def test_slerp_batched_t(self):
        q0 = torch.tensor([[1.0, 0, 0, 0]] * 3, dtype=torch.float64)
        q1 = matrix_to_quat(rotation_about("z", torch.tensor([90.0] * 3, dtype=torch.float64)))
        q = quat_slerp(q0, q1, torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64))
        theta, _ = heading_tilt(quat_to_matrix(q), up="z")
        torch.testing.assert_close(theta, torch.tensor([0.0, 45.0, 90.0], dtype=torch.float64))

    def test_exception(self):
        with pytest.raises(ValueError, match="q_wxyz"):
            quat_to_matrix(torch.zeros(3))
        with pytest.raises(ValueError, match="q2"):
            quat_multiply(torch.zeros(4), torch.zeros(3))


class TestAxisAngle:
    def test_round_trip(self, device, dtype):
        g = torch.Generator().manual_seed(7)
        v = (torch.randn(100, 3, generator=g, dtype=torch.float64)).to(device, dtype)
        v = v / v.norm(dim=-1, keepdim=True) * torch.linspace(1e-7, math.pi - 1e-3, 100, dtype=dtype, device=device)[:, None]
        torch.testing.assert_close(matrix_to_axis_angle(axis_angle_to_matrix(v)), v,
                                   atol=1e-9 if dtype == torch.float64 else 1e-4, rtol=0)

    def test_degrees_flag(self):
        v = torch.tensor([0.0, 0.0, 30.0], dtype=torch.float64)
        torch.testing.assert_close(axis_angle_to_matrix(v, degrees=True), rotation_about("z", torch.tensor(30.0, dtype=torch.float64)))
        torch.testing.assert_close(matrix_to_axis_angle(axis_angle_to_matrix(v, degrees=True), degrees=True), v)


class TestHeadingTilt:
    @pytest.mark.parametrize("up", ["y", "z"])
    def test_split(self, up, device, dtype):
        a = _random_angles(100, 3, torch.float64, device, seed=8)
        R = euler_to_matrix(a, "ZXY").to(dtype)
        theta, tilt = heading_tilt(R, up)
        torch.testing.assert_close(rotation_about(up, theta) @ tilt, R, atol=_tol(dtype) * 10, rtol=0)
        # the tilt's axis is perpendicular to up: it leaves no twist about up
        k = {"y": 1, "z": 2}[up]
        aa = matrix_to_axis_angle(tilt)
        assert aa[:, k].abs().max() < (1e-9 if dtype == torch.float64 else 1e-4)
        assert (theta > -180).all() and (theta <= 180).all()

    def test_pure_yaw_and_channel_order(self):
        # heading of yaw(θ) @ small tilt is θ whatever Euler order produced the matrix
        yaw = torch.tensor([-170.0, -30.0, 0.0, 45.0, 179.0], dtype=torch.float64)
        tilt = axis_angle_to_matrix(torch.tensor([8.0, 0.0, -5.0], dtype=torch.float64), degrees=True)  # axis ⟂ y
        R = rotation_about("y", yaw) @ tilt
        for order in TAIT_BRYAN_ORDERS:
            R2 = euler_to_matrix(matrix_to_euler(R, order), order)
            theta, _ = heading_tilt(R2, "y")
            torch.testing.assert_close(theta, yaw)

    def test_exception(self):
        with pytest.raises(ValueError, match="'up'"):
            heading_tilt(torch.eye(3), up="x")
        with pytest.raises(ValueError, match="'axis'"):
            rotation_about("w", torch.tensor(1.0))
