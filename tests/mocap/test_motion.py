"""Skeleton and Motion: FK against a per-joint, per-frame loop; resample, slice, repeat."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchsil.mocap.motion import Motion
from torchsil.mocap.rotations import euler_to_matrix, heading_tilt, rotation_about
from torchsil.mocap.skeleton import Skeleton


def _ref_rot(angles, order):
    R = np.eye(3)
    for a, letter in zip(angles, order):
        c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
        R = R @ {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
                 "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
                 "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[letter]
    return R


def _ref_fk(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Slow forward kinematics: every frame, every joint, in plain numpy."""
    sk = motion.skeleton
    T, J = motion.num_frames, sk.num_joints
    eul = motion.euler_deg.double().cpu().numpy()
    root = motion.root_positions.double().cpu().numpy()
    off = sk.offsets.double().cpu().numpy()
    P = np.zeros((T, J, 3))
    E = np.zeros((T, len(sk.end_sites), 3))
    for t in range(T):
        Rw = [None] * J
        for j in range(J):
            L = _ref_rot(eul[t, j, : len(sk.rotation_orders[j])], sk.rotation_orders[j])
            p = sk.parents[j]
            if p < 0:
                Rw[j], P[t, j] = L, root[t]
            else:
                Rw[j], P[t, j] = Rw[p] @ L, P[t, p] + Rw[p] @ off[j]
        for e, (j, site) in enumerate(sorted(sk.end_sites.items())):
            E[t, e] = P[t, j] + Rw[j] @ site.double().cpu().numpy()
    return P, E


def _toy_skeleton(dtype=torch.float64, device="cpu") -> Skeleton:
    names = ("hips", "spine", "head", "l_thigh", "l_knee", "r_thigh", "r_knee", "marker")
    parents = (-1, 0, 1, 0, 3, 0, 5, 2)
    off = torch.tensor([[0, 1, 0], [0, 0.3, 0], [0, 0.4, 0.05], [0.1, -0.05, 0], [0, -0.45, 0],
                        [-0.1, -0.05, 0], [0, -0.45, 0.01], [0, 0.1, 0.1]], dtype=dtype, device=device)
    orders = ("ZYX", "XYZ", "ZXY", "YZX", "X", "XZY", "ZX", "")
    sites = {2: torch.tensor([0, 0.2, 0], dtype=dtype, device=device),
             4: torch.tensor([0, -0.4, 0.1], dtype=dtype, device=device),
             6: torch.tensor([0, -0.4, 0.1], dtype=dtype, device=device)}
    return Skeleton(names, parents, off, orders, sites, "y")


def _toy_motion(T=12, dtype=torch.float64, device="cpu", seed=0, loop=False) -> Motion:
    sk = _toy_skeleton(dtype, device)
    g = torch.Generator().manual_seed(seed)
    e = torch.cumsum((torch.rand(T, sk.num_joints, 3, generator=g, dtype=torch.float64) - 0.5) * 30, dim=0)
    for j, o in enumerate(sk.rotation_orders):
        e[:, j, len(o):] = 0
    root = torch.cumsum(torch.rand(T, 3, generator=g, dtype=torch.float64) * 0.05, dim=0) + torch.tensor([0, 1.0, 0], dtype=torch.float64)
    return Motion(sk, root.to(device, dtype), e.to(device, dtype), 1 / 30, name="toy", loop=loop)


class TestSkeleton:
    def test_structure(self):
        sk = _toy_skeleton()
        assert sk.num_joints == 8 and sk.index("l_knee") == 4 and sk.children(0) == [1, 3, 5]
        assert sk.children(2) == [7]
        with pytest.raises(KeyError, match="nose"):
            sk.index("nose")

    def test_rest_and_height(self):
        sk = _toy_skeleton()
        rest = sk.rest_positions()
        torch.testing.assert_close(rest[4], torch.tensor([0.1, 0.5, 0.0], dtype=torch.float64))
        # top: head end site at 1 + 0.3 + 0.4 + 0.2 = 1.9; bottom: knee end sites at 1 - 0.05 - 0.45 - 0.4 = 0.1
        assert sk.height() == pytest.approx(1.8)

    def test_equality_and_to(self):
        a, b = _toy_skeleton(), _toy_skeleton()
        assert a == b and hash(a) == hash(b)
        assert a.to(dtype=torch.float32).offsets.dtype == torch.float32
        c = Skeleton(a.joint_names, a.parents, a.offsets * 2, a.rotation_orders, a.end_sites, a.up)
        assert a != c

    def test_exception(self):
        sk = _toy_skeleton()
        with pytest.raises(ValueError, match="topologically sorted"):
            Skeleton(("a", "b"), (-1, 1), torch.zeros(2, 3, dtype=torch.float64), ("", ""))
        with pytest.raises(ValueError, match="unique"):
            Skeleton(("a", "a"), (-1, 0), torch.zeros(2, 3, dtype=torch.float64), ("", ""))
        with pytest.raises(ValueError, match="offsets"):
            Skeleton(("a", "b"), (-1, 0), torch.zeros(3, 3, dtype=torch.float64), ("", ""))
        with pytest.raises(ValueError, match="rotation_orders"):
            Skeleton(("a", "b"), (-1, 0), torch.zeros(2, 3, dtype=torch.float64), ("", "XW"))
        with pytest.raises(ValueError, match="'up'"):
            Skeleton(sk.joint_names, sk.parents, sk.offsets, sk.rotation_orders, {}, "x")
        with pytest.raises(ValueError, match="end_sites"):
            Skeleton(("a",), (-1,), torch.zeros(1, 3, dtype=torch.float64), ("",), {3: torch.zeros(3)})


class TestForwardKinematics:
    def test_against_loop(self, device, dtype):
        m = _toy_motion(dtype=dtype, device=device)
        P_ref, E_ref = _ref_fk(m)
        tol = 1e-12 if dtype == torch.float64 else 1e-5
        P = m.joint_positions()
        assert P.shape == (12, 8, 3) and P.dtype == dtype and P.device.type == device.type
        np.testing.assert_allclose(P.double().cpu().numpy(), P_ref, atol=tol)
        np.testing.assert_allclose(m.end_site_positions().double().cpu().numpy(), E_ref, atol=tol)

    def test_local_rotations(self):
        m = _toy_motion()
        L = m.local_rotations()
        for j, o in enumerate(m.skeleton.rotation_orders):
            torch.testing.assert_close(L[:, j], euler_to_matrix(m.euler_deg[:, j, : len(o)], o))

    def test_rest_pose(self):
        m = _toy_motion()
        m0 = Motion(m.skeleton, m.skeleton.offsets[:1].expand(3, 3).clone(), torch.zeros(3, 8, 3, dtype=torch.float64), 0.1)
        torch.testing.assert_close(m0.joint_positions()[1], m.skeleton.rest_positions())

    def test_gradcheck(self):
        m = _toy_motion(T=2)
        e = m.euler_deg.clone().requires_grad_(True)

        def fk(x):
            mask = torch.ones_like(x)
            for j, o in enumerate(m.skeleton.rotation_orders):
                mask[:, j, len(o):] = 0
            return Motion(m.skeleton, m.root_positions, x * mask, m.frame_time).joint_positions()

        assert torch.autograd.gradcheck(fk, (e,))

    def test_exception(self):
        m = _toy_motion()
        with pytest.raises(ValueError, match="euler_deg"):
            Motion(m.skeleton, m.root_positions, m.euler_deg[:, :3], m.frame_time)
        bad = m.euler_deg.clone()
        bad[0, 4, 2] = 1.0  # l_knee has a single channel
        with pytest.raises(ValueError, match="l_knee"):
            Motion(m.skeleton, m.root_positions, bad, m.frame_time)
        with pytest.raises(ValueError, match="frame_time"):
            Motion(m.skeleton, m.root_positions, m.euler_deg, 0.0)
        with pytest.raises(ValueError, match="share dtype"):
            Motion(m.skeleton, m.root_positions.float(), m.euler_deg, m.frame_time)


class TestResample:
    def test_half_fps_halves_frames(self):
        for T in (100, 101, 344):
            m = _toy_motion(T=T)
            r = m.resample(m.fps / 2)
            assert r.num_frames == (T - 1) // 2 + 1 and r.fps == pytest.approx(15.0)
            # every other source frame is hit exactly
            torch.testing.assert_close(r.root_positions, m.root_positions[::2])
            torch.testing.assert_close(r.local_rotations(), m.local_rotations()[::2])
            torch.testing.assert_close(r.euler_deg, m.euler_deg[::2])

    def test_slerp_midpoint(self, device, dtype):
        sk = Skeleton(("root", "arm"), (-1, 0), torch.tensor([[0, 0, 0], [1, 0, 0]], dtype=dtype, device=device),
                      ("ZYX", "X"))
        e = torch.tensor([[[0.0, 0.0, 0.0], [10.0, 0, 0]], [[170.0, 0.0, 0.0], [50.0, 0, 0]]], dtype=dtype, device=device)
        root = torch.tensor([[0.0, 0, 0], [2.0, 4.0, 0]], dtype=dtype, device=device)
        r = Motion(sk, root, e, 0.1).resample(20.0)
        assert r.num_frames == 3
        torch.testing.assert_close(r.euler_deg[1], torch.tensor([[85.0, 0, 0], [30.0, 0, 0]], dtype=dtype, device=device))
        torch.testing.assert_close(r.root_positions[1], torch.tensor([1.0, 2.0, 0], dtype=dtype, device=device))

    def test_slerp_general_rotation(self):
        # a 3-channel joint: the midpoint is the rotation halfway along the geodesic
        sk = Skeleton(("root",), (-1,), torch.zeros(1, 3, dtype=torch.float64), ("ZXY",))
        a0 = torch.tensor([30.0, -20.0, 10.0], dtype=torch.float64)
        R0 = euler_to_matrix(a0, "ZXY")
        half = rotation_about("x", torch.tensor(35.0, dtype=torch.float64))
        from torchsil.mocap.rotations import matrix_to_euler
        a1 = matrix_to_euler(half @ half @ R0, "ZXY")
        m = Motion(sk, torch.zeros(2, 3, dtype=torch.float64), torch.stack((a0, a1))[:, None], 1.0)
        r = m.resample(2.0)
        torch.testing.assert_close(r.local_rotations()[1, 0], half @ R0)

    def test_single_channel_wrap(self):
        # regression: a 1-channel joint stored as 170 then -170 (a file wrapping at 180) must pass through 180
        sk = Skeleton(("root", "knee"), (-1, 0), torch.zeros(2, 3, dtype=torch.float64), ("ZYX", "X"))
        e = torch.tensor([[[0.0, 0, 0], [170.0, 0, 0]], [[0.0, 0, 0], [-170.0, 0, 0]]], dtype=torch.float64)
        r = Motion(sk, torch.zeros(2, 3, dtype=torch.float64), e, 0.1).resample(20.0)
        assert r.euler_deg[1, 1, 0].item() == pytest.approx(180.0)
        assert r.euler_deg[2, 1, 0].item() == pytest.approx(190.0)  # continuous, the same rotation as -170

    def test_keeps_angle_branch(self):
        # angles beyond 180 (unwrapped) stay on the same branch after resampling
        sk = Skeleton(("root",), (-1,), torch.zeros(1, 3, dtype=torch.float64), ("YXZ",))
        t = torch.arange(30, dtype=torch.float64)
        e = torch.stack((200.0 + 10 * t, 5 * torch.sin(t / 3), 0 * t), dim=-1)[:, None]
        r = Motion(sk, torch.zeros(30, 3, dtype=torch.float64), e, 0.1).resample(20.0)
        torch.testing.assert_close(r.euler_deg[::2, 0, 0], e[:, 0, 0])

    def test_exception(self):
        with pytest.raises(ValueError, match="fps"):
            _toy_motion().resample(0)


class TestSliceRepeat:
    def test_slice(self):
        m = _toy_motion()
        s = m.slice(2, -3)
        assert s.num_frames == 7
        torch.testing.assert_close(s.euler_deg, m.euler_deg[2:9])
        with pytest.raises(ValueError, match="empty"):
            m.slice(5, 5)

    def _turning_loop(self, T=21):
        sk = Skeleton(("root", "leg"), (-1, 0), torch.tensor([[0, 0, 0], [0, -1.0, 0]], dtype=torch.float64),
                      ("YXZ", "X"), {1: torch.tensor([0, -1.0, 0], dtype=torch.float64)})
        t = torch.linspace(0, 1, T, dtype=torch.float64)
        # walks 1 m along +x while turning 30 degrees to the left, swinging the leg; tilt of a few degrees
        heading = 30.0 * t
        e = torch.stack((torch.stack((heading, 3 * torch.sin(2 * math.pi * t), 2 + 0 * t), -1),
                         torch.stack((20 * torch.sin(2 * math.pi * t), 0 * t, 0 * t), -1)), dim=1)
        root = torch.stack((t, 0.9 + 0.02 * torch.cos(4 * math.pi * t), 0.1 * t), -1)
        return Motion(sk, root, e, 1 / 30, loop=True)

    def test_repeat_continuous(self):
        m = self._turning_loop()
        r = m.repeat(3)
        T = m.num_frames
        assert r.num_frames == 3 * (T - 1) + 1 and r.loop
        torch.testing.assert_close(r.euler_deg[:T], m.euler_deg)
        steps = (r.root_positions[1:] - r.root_positions[:-1]).norm(dim=-1)
        src = (m.root_positions[1:] - m.root_positions[:-1]).norm(dim=-1)
        assert steps.max() <= src.max() * 1.0001  # no jump at the seams
        theta, _ = heading_tilt(r.local_rotations()[:, 0], "y")
        d = torch.remainder(theta[1:] - theta[:-1] + 180, 360) - 180
        assert d.abs().max() < 2.0 and float(d.sum()) == pytest.approx(90.0, abs=1e-6)
        # the root angles stay continuous (heading grows past the first cycle's range)
        assert (r.euler_deg[1:, 0] - r.euler_deg[:-1, 0]).abs().max() < 4.0
        # explicit: frame T-1+k of cycle 1 equals G(frame k) where G turns by 30 deg about y and carries the root
        G = rotation_about("y", torch.tensor(30.0, dtype=torch.float64))
        p0 = m.root_positions[0] * torch.tensor([1, 0, 1.0], dtype=torch.float64)
        pl = m.root_positions[-1] * torch.tensor([1, 0, 1.0], dtype=torch.float64)
        want = (m.joint_positions()[5] - p0) @ G.T + pl
        torch.testing.assert_close(r.joint_positions()[T - 1 + 5], want)

    def test_repeat_heights_unchanged(self):
        m = self._turning_loop()
        r = m.repeat(4)
        torch.testing.assert_close(r.root_positions[:, 1], torch.cat([m.root_positions[:, 1]] + [m.root_positions[1:, 1]] * 3))

    def test_exception(self):
        m = _toy_motion()
        with pytest.raises(ValueError, match="looping"):
            m.repeat(2)
        with pytest.raises(ValueError, match="'n'"):
            self._turning_loop().repeat(0)

    def test_to(self):
        m = _toy_motion()
        m32 = m.to(dtype=torch.float32)
        assert m32.euler_deg.dtype == torch.float32 and m32.skeleton.offsets.dtype == torch.float32
        torch.testing.assert_close(m32.joint_positions().double(), m.joint_positions(), atol=1e-5, rtol=0)
