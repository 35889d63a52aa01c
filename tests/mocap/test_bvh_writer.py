"""The numpy BVH writer (runtime.bvh) and its torch shell save_bvh: one text from both, a round trip through
load_bvh on every motion (to the six decimals the file holds), the hierarchy from an export's codec json, errors;
load_bvh's errors for folders and out-of-bounds Frame Times."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchsil.mocap.bvh import BVHError, hierarchy_of, load_bvh, save_bvh
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.mocap.motion import Motion
from torchsil.runtime.bvh import BVHHierarchy, bvh_text, check_frame_time


@pytest.fixture(scope="module")
def motions():
    walk = load_deepmimic("humanoid3d_walk")
    g = torch.Generator().manual_seed(0)
    pad = torch.tensor([[c >= len(o) for c in range(3)] for o in walk.skeleton.rotation_orders])  # [J, 3]
    noise = 50 * torch.randn(walk.euler_deg.shape, generator=g, dtype=torch.float64).masked_fill(pad, 0.0)
    noisy = Motion(walk.skeleton, walk.root_positions + torch.randn(walk.root_positions.shape, generator=g,
                                                                    dtype=torch.float64),
                   walk.euler_deg + noise, 1 / 60, name="noisy")
    return [walk, load_deepmimic("walker/turn_left0"), noisy]


def test_round_trip_and_numpy_core(motions, tmp_path):
    for k, m in enumerate(motions):
        path = save_bvh(m, tmp_path / f"m{k}.bvh")
        text = bvh_text(hierarchy_of(m.skeleton), m.root_positions.numpy(), m.euler_deg.numpy(), m.frame_time)
        assert path.read_bytes() == text.encode("utf-8"), m.name  # the torch shell writes the numpy core's text
        back = load_bvh(path)
        idx = [back.skeleton.joint_names.index(n) for n in m.skeleton.joint_names]  # the file lists joints depth first
        assert torch.allclose(back.euler_deg[:, idx], m.euler_deg, atol=1e-6), m.name
        assert torch.allclose(back.root_positions, m.root_positions, atol=1e-6), m.name
        assert torch.allclose(back.skeleton.offsets[idx], m.skeleton.offsets, atol=1e-6), m.name
        assert abs(back.frame_time - m.frame_time) < 1e-6, m.name


def test_hierarchy_from_codec_json(motions):
    from torchsil.deploy.onnx_export import codec_to_json
    from torchsil.mocap.pose import PoseCodec

    m = motions[0]
    h = BVHHierarchy.from_codec_json(codec_to_json(PoseCodec.from_motions([m])))
    ref = bvh_text(hierarchy_of(m.skeleton), m.root_positions.numpy(), m.euler_deg.numpy(), m.frame_time)
    assert bvh_text(h, m.root_positions.numpy(), m.euler_deg.numpy(), m.frame_time) == ref
    with pytest.raises(ValueError, match="lacks the key 'parents'"):
        BVHHierarchy.from_codec_json({"skeleton": {"joint_names": ["a"]}})


def test_exception(motions, tmp_path):
    m = motions[0]
    h = hierarchy_of(m.skeleton)
    with pytest.raises(ValueError, match="euler_deg"):
        bvh_text(h, m.root_positions.numpy(), m.euler_deg.numpy()[:, :3], m.frame_time)
    with pytest.raises(ValueError, match="frame_time"):
        bvh_text(h, m.root_positions.numpy(), m.euler_deg.numpy(), 1e6)
    with pytest.raises(ValueError, match="frame_time"):
        check_frame_time(float("nan"))
    bad = m.euler_deg.clone()
    bad[3, 2, 0] = float("nan")
    with pytest.raises(ValueError, match="nan"):
        save_bvh(Motion(m.skeleton, m.root_positions, bad, m.frame_time), tmp_path / "bad.bvh")
    assert not (tmp_path / "bad.bvh").exists() and list(tmp_path.iterdir()) == []


def test_load_bvh_folder_and_frame_time_bounds(motions, tmp_path):
    with pytest.raises(IsADirectoryError, match="is a folder"):
        load_bvh(tmp_path)
    with pytest.raises(FileNotFoundError):
        load_bvh(tmp_path / "missing.bvh")
    text = save_bvh(motions[0], tmp_path / "w.bvh").read_text()
    ft_line = next(line for line in text.splitlines() if line.startswith("Frame Time:"))
    for ft in ("1e6", "0.00001", "0"):
        path = tmp_path / "ft.bvh"
        path.write_text(text.replace(ft_line, f"Frame Time: {ft}"))
        with pytest.raises(BVHError, match="Frame Time between"):
            load_bvh(path)
