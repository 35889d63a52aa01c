"""DeepMimic clips from pybullet_data: skeleton, Euler conversion against quaternion FK, repeat seams."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from torchsil.mocap.deepmimic import (JOINTS, ROTATION_ORDERS, default_clips, humanoid_skeleton, load_deepmimic,
                                motions_dir)
from torchsil.mocap.rotations import heading_tilt

WALKS = ["humanoid3d_walk", "walker/0walk_forward", "walker/turn_left0", "walker/turn_left1",
         "walker/turn_right0", "walker/turn_right1"]


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _ref_fk(frames: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Joint positions straight from the clip's quaternions and knee angles, one frame at a time."""
    out = np.zeros((len(frames), len(JOINTS), 3))
    for t, f in enumerate(frames):
        col, Rw = 4, []
        for j, (_, parent, dof) in enumerate(JOINTS):
            if dof == 4:
                L = _quat_matrix(f[col:col + 4])
            else:
                c, s = np.cos(f[col]), np.sin(f[col])
                L = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            col += dof
            if parent < 0:
                Rw.append(L)
                out[t, j] = f[1:4]
            else:
                Rw.append(Rw[parent] @ L)
                out[t, j] = out[t, parent] + Rw[parent] @ offsets[j]
    return out


@pytest.fixture(scope="module")
def clips() -> dict:
    return {name: load_deepmimic(name) for name in default_clips()}


class TestSkeleton:
    def test_smoke(self):
        sk = humanoid_skeleton()
        assert sk.num_joints == 13 and sk.joint_names[0] == "root" and sk.up == "y"
        assert sk.rotation_orders == ROTATION_ORDERS
        assert [sk.rotation_orders[sk.index(n)] for n in ("right_knee", "left_elbow")] == ["Z", "Z"]
        assert sorted(sk.end_sites) == [sk.index(n) for n in ("neck", "right_ankle", "right_elbow", "left_ankle", "left_elbow")]
        # chest attach point in DeepMimic's humanoid3d.txt is 0.236151 = 0.944604 * 0.25
        torch.testing.assert_close(sk.offsets[sk.index("chest")], torch.tensor([0, 0.236151, 0], dtype=torch.float64))

    def test_height(self):
        assert 1.6 <= humanoid_skeleton().height() <= 1.8

    def test_scale_matches_clips(self, clips):
        # standing leg (root to sole in the rest pose) vs the root height while walking (knees a little bent)
        sk = humanoid_skeleton()
        leg = float(sk.rest_positions()[0, 1] - sk.end_site_rest_positions()[:, 1].min())
        for name in WALKS:
            ratio = float(clips[name].root_positions[:, 1].mean()) / leg
            assert 0.93 <= ratio <= 1.0, (name, ratio)

    def test_fresh_copies(self):
        a = humanoid_skeleton()
        h = a.height()
        a.offsets.mul_(2.0)
        for site in a.end_sites.values():
            site.mul_(2.0)
        assert a.height() == pytest.approx(2 * h)
        assert humanoid_skeleton().height() == pytest.approx(h)  # the cache was not touched


class TestClips:
    def test_all_load(self, clips):
        assert len(clips) >= 20 and "humanoid3d_walk" in clips and "walker/turn_left0" in clips
        assert "laikago_walk" not in clips
        for name, m in clips.items():
            doc = json.loads((motions_dir() / f"{name}.txt").read_text())
            assert m.skeleton.num_joints == 13 and m.loop == (doc["Loop"] == "wrap"), name
            assert m.euler_deg.dtype == torch.float64 and torch.isfinite(m.euler_deg).all()
            assert 15.0 <= m.fps <= 61.0, name
            if name != "humanoid3d_roll":
                assert m.num_frames == len(doc["Frames"]) and m.frame_time == pytest.approx(doc["Frames"][0][0])

    def test_euler_matches_quaternion_fk(self, clips):
        offsets = humanoid_skeleton().offsets.numpy()
        for name, m in clips.items():
            if name == "humanoid3d_roll":
                continue  # resampled to a uniform grid, compared below
            frames = np.asarray(json.loads((motions_dir() / f"{name}.txt").read_text())["Frames"])
            np.testing.assert_allclose(m.joint_positions().numpy(), _ref_fk(frames, offsets), atol=1e-9, err_msg=name)

    def test_continuous_angles(self, clips):
        for name, m in clips.items():
            step = (m.euler_deg[1:] - m.euler_deg[:-1]).abs()
            assert step.max() < 180.0, name  # no 360 wraps, no jumps to the other Euler branch

    def test_uneven_frames_resampled(self, clips):
        m = clips["humanoid3d_roll"]
        frames = np.asarray(json.loads((motions_dir() / "humanoid3d_roll.txt").read_text())["Frames"])
        total = frames[:-1, 0].sum()
        assert m.frame_time == pytest.approx(float(np.median(frames[:-1, 0])))
        assert m.duration == pytest.approx(total, abs=m.frame_time)
        # first and last frames are source frames
        ref = _ref_fk(frames[[0, -1]], humanoid_skeleton().offsets.numpy())
        np.testing.assert_allclose(m.joint_positions()[0].numpy(), ref[0], atol=1e-9)

    def test_feet_on_ground_when_walking(self, clips):
        for name in WALKS:
            m = clips[name]
            sk = m.skeleton
            feet = [sorted(sk.end_sites).index(sk.index(n)) for n in ("right_ankle", "left_ankle")]
            lower = m.end_site_positions()[:, feet, 1].min(dim=1).values  # [T]: the stance foot's toe height
            assert -0.02 <= float(lower.min()) and float(lower.max()) <= 0.05, name

    def test_exception(self):
        with pytest.raises(FileNotFoundError, match="humanoid3d_walk"):
            load_deepmimic("humanoid3d_moonwalk")
        with pytest.raises(ValueError, match="44 numbers"):
            load_deepmimic("laikago_walk")
        with pytest.raises(ValueError, match="repeat"):
            load_deepmimic("humanoid3d_kick", repeat=2)
        with pytest.raises(ValueError, match="'repeat'"):
            load_deepmimic("humanoid3d_walk", repeat=0)


class TestRepeat:
    @pytest.mark.parametrize("name", ["humanoid3d_walk", "walker/turn_left0", "walker/turn_right1"])
    def test_repeat_walk(self, name, clips):
        m = clips[name]
        r = load_deepmimic(name, repeat=3)
        T = m.num_frames
        assert r.num_frames == 3 * (T - 1) + 1  # 3 cycles; the seam frame shared
        assert r.duration == pytest.approx(3 * m.duration)
        torch.testing.assert_close(r.euler_deg[:T], m.euler_deg)
        torch.testing.assert_close(r.euler_deg[T:, 1:], torch.cat([m.euler_deg[1:, 1:]] * 2))
        # root: no jump at the seams, horizontally or in heading
        steps = (r.root_positions[1:] - r.root_positions[:-1]).norm(dim=-1)
        src = (m.root_positions[1:] - m.root_positions[:-1]).norm(dim=-1)
        assert steps.max() <= src.max() * 1.0001
        theta, _ = heading_tilt(r.local_rotations()[:, 0], "y")
        d = torch.remainder(theta[1:] - theta[:-1] + 180, 360) - 180
        th0, _ = heading_tilt(m.local_rotations()[:, 0], "y")
        d0 = torch.remainder(th0[1:] - th0[:-1] + 180, 360) - 180
        assert d.abs().max() <= d0.abs().max() + 1e-9
        assert float(d.sum()) == pytest.approx(3 * float(d0.sum()), abs=1e-6)
        # the walk carries on: net displacement of 3 cycles, each turned by the cycle's heading change
        assert float((r.root_positions[-1] - r.root_positions[0])[[0, 2]].norm()) > 2.0 * float(
            (m.root_positions[-1] - m.root_positions[0])[[0, 2]].norm())
        assert (r.euler_deg[1:] - r.euler_deg[:-1]).abs().max() < 180.0


def test_clip_name_through_a_symlinked_package_dir(tmp_path, monkeypatch):
    """A venv reached through a symlink (pybullet_data's path unresolved, the clip's path resolved) still names
    clips by their path under the motions folder, not by a failed relative_to."""
    import torchsil.mocap.deepmimic as dm

    real = dm._data_path()
    link = tmp_path / "pybullet_data"
    link.symlink_to(real, target_is_directory=True)
    monkeypatch.setattr(dm, "_data_path", lambda: link)
    assert load_deepmimic("humanoid3d_walk").name == "humanoid3d_walk"
    assert load_deepmimic(link / "data" / "motions" / "humanoid3d_run.txt").name == "humanoid3d_run"
