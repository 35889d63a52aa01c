"""The numpy BVH writer (runtime.bvh) and its torch shell save_bvh against the writer they replaced, kept here
as the reference; load_bvh's errors for folders and out-of-bounds Frame Times."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchsil.mocap.bvh import BVHError, hierarchy_of, load_bvh, save_bvh
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.mocap.motion import Motion
from torchsil.runtime.bvh import BVHHierarchy, bvh_text, check_frame_time


def reference_bvh_text(motion: Motion) -> str:
    """The torch writer as it was before the numpy core (torchsil 0.1 mocap/bvh.py _bvh_text), verbatim."""
    sk = motion.skeleton
    out: list[str] = ["HIERARCHY"]
    children: dict[int, list[int]] = {j: [] for j in range(sk.num_joints)}
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[p].append(j)
    offsets = sk.offsets.detach().cpu().double().tolist()
    sites = {j: o.detach().cpu().double().tolist() for j, o in sk.end_sites.items()}

    def fmt3(v):
        return " ".join(f"{x:.6f}" for x in v)

    order: list[int] = []

    def write(j: int, depth: int) -> None:
        order.append(j)
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {sk.joint_names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {fmt3(offsets[j])}")
        rot = [f"{a}rotation" for a in sk.rotation_orders[j]]
        chans = (["Xposition", "Yposition", "Zposition"] if j == 0 else []) + rot
        out.append(f"{ind}\tCHANNELS {len(chans)}" + "".join(f" {c}" for c in chans))
        for c in children[j]:
            write(c, depth + 1)
        if j in sites:
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET {fmt3(sites[j])}")
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    write(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {motion.num_frames}")
    out.append(f"Frame Time: {motion.frame_time:.10g}")
    root = motion.root_positions.detach().cpu().double().numpy()
    eul = motion.euler_deg.detach().cpu().double().numpy()
    cols = [root] + [eul[:, j, : len(sk.rotation_orders[j])] for j in order if sk.rotation_orders[j]]
    table = np.concatenate(cols, axis=1)
    for row in table:
        out.append(" ".join(f"{v:.6f}" for v in row))
    return "\n".join(out) + "\n"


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


def test_same_bytes_as_the_old_writer(motions, tmp_path):
    for k, m in enumerate(motions):
        path = save_bvh(m, tmp_path / f"m{k}.bvh")
        assert path.read_bytes() == reference_bvh_text(m).encode("utf-8"), m.name


def test_round_trip_and_numpy_core(motions, tmp_path):
    m = motions[0]
    h = hierarchy_of(m.skeleton)
    text = bvh_text(h, m.root_positions.numpy(), m.euler_deg.numpy(), m.frame_time)
    assert text == reference_bvh_text(m)
    back = load_bvh(save_bvh(m, tmp_path / "w.bvh"))
    idx = [back.skeleton.joint_names.index(n) for n in m.skeleton.joint_names]  # the file lists joints depth first
    assert torch.allclose(back.euler_deg[:, idx], m.euler_deg, atol=1e-6)


def test_hierarchy_from_codec_json(motions):
    from torchsil.deploy.onnx_export import codec_to_json
    from torchsil.mocap.pose import PoseCodec

    m = motions[0]
    h = BVHHierarchy.from_codec_json(codec_to_json(PoseCodec.from_motions([m])))
    assert bvh_text(h, m.root_positions.numpy(), m.euler_deg.numpy(), m.frame_time) == reference_bvh_text(m)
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
    text = reference_bvh_text(motions[0])
    ft_line = next(line for line in text.splitlines() if line.startswith("Frame Time:"))
    for ft in ("1e6", "0.00001", "0"):
        path = tmp_path / "ft.bvh"
        path.write_text(text.replace(ft_line, f"Frame Time: {ft}"))
        with pytest.raises(BVHError, match="Frame Time between"):
            load_bvh(path)
