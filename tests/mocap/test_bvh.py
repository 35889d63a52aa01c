"""BVH reading and writing: a tiny hand-written file, malformed variants, and the real captures in ../shared."""
from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
import torch

from torchsil.mocap.bvh import BVHError, guess_up_axis, load_bvh, save_bvh
from torchsil.mocap.rotations import euler_to_matrix

TINY = """HIERARCHY
ROOT Hips
{
\tOFFSET 0.0 0.0 0.0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Chest
\t{
\t\tOFFSET 0.0 5.0 0.0
\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\tJOINT Head
\t\t{
\t\t\tOFFSET 0.0 4.0 0.0
\t\t\tCHANNELS 0
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0.0 2.0 0.0
\t\t\t}
\t\t}
\t}
\tJOINT LeftLeg
\t{
\t\tOFFSET 1.0 -1.0 0.0
\t\tCHANNELS 3 Xrotation Zrotation Yrotation
\t\tJOINT LeftKnee
\t\t{
\t\t\tOFFSET 0.0 -4.0 0.0
\t\t\tCHANNELS 1 Xrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0.0 -4.0 0.5
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.04
0.0 9.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0
1.0 9.5 -2.0 90.0 10.0 -20.0 5.0 15.0 -25.0 30.0 0.5 -0.25 45.0
2.0 9.0 -4.0 179.5 -10.0 20.0 -5.0 -15.0 25.0 -30.0 -0.5 0.25 90.0
"""
TINY_LINES = TINY.splitlines()
ROW1 = TINY_LINES.index("MOTION") + 4  # 1-based line of the first frame row


def _write(tmp_path: Path, text: str, name: str = "tiny.bvh") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _line_of(text: str, needle: str, nth: int = 0) -> int:
    hits = [i + 1 for i, l in enumerate(text.splitlines()) if needle in l]
    return hits[nth]


class TestTiny:
    def test_smoke(self, tmp_path):
        m = load_bvh(_write(tmp_path, TINY))
        sk = m.skeleton
        assert sk.joint_names == ("Hips", "Chest", "Head", "LeftLeg", "LeftKnee")
        assert sk.parents == (-1, 0, 1, 0, 3)
        assert sk.rotation_orders == ("ZXY", "ZYX", "", "XZY", "X")
        assert sorted(sk.end_sites) == [2, 4] and sk.up == "y"
        assert m.num_frames == 3 and m.frame_time == 0.04 and m.fps == pytest.approx(25.0)
        assert m.name == "tiny" and not m.loop and m.euler_deg.dtype == torch.float64
        torch.testing.assert_close(m.root_positions[1], torch.tensor([1.0, 9.5, -2.0], dtype=torch.float64))
        torch.testing.assert_close(m.euler_deg[1], torch.tensor(
            [[90.0, 10.0, -20.0], [5.0, 15.0, -25.0], [0, 0, 0], [30.0, 0.5, -0.25], [45.0, 0, 0]], dtype=torch.float64))
        # height: head end site (5 + 4 + 2 = 11) down to the knee end site (-1 - 4 - 4 = -9)
        assert sk.height() == pytest.approx(20.0)

    def test_fk_by_hand(self, tmp_path):
        m = load_bvh(_write(tmp_path, TINY))
        p = m.joint_positions()[1]
        R_root = euler_to_matrix(torch.tensor([90.0, 10.0, -20.0], dtype=torch.float64), "ZXY")
        chest = torch.tensor([1.0, 9.5, -2.0], dtype=torch.float64) + R_root @ torch.tensor([0, 5.0, 0], dtype=torch.float64)
        torch.testing.assert_close(p[1], chest)

    def test_crlf_and_spaces(self, tmp_path):
        text = TINY.replace("\t", "    ").replace("\n", "\r\n")
        m = load_bvh(_write(tmp_path, text))
        assert m.num_frames == 3 and m.skeleton.num_joints == 5

    def test_round_trip(self, tmp_path):
        m = load_bvh(_write(tmp_path, TINY))
        out = save_bvh(m, tmp_path / "out.bvh")
        m2 = load_bvh(out)
        assert m2.skeleton == m.skeleton and m2.frame_time == m.frame_time
        torch.testing.assert_close(m2.euler_deg, m.euler_deg, atol=5e-7, rtol=0)
        torch.testing.assert_close(m2.root_positions, m.root_positions, atol=5e-7, rtol=0)
        assert "CHANNELS 0" in out.read_text() and "Xrotation Zrotation Yrotation" in out.read_text()

    def test_position_channel_order(self, tmp_path):
        text = TINY.replace("CHANNELS 6 Xposition Yposition Zposition", "CHANNELS 6 Zposition Xposition Yposition")
        m = load_bvh(_write(tmp_path, text))
        # the columns are z, x, y in the file: (1.0, 9.5, -2.0) -> x = 9.5, y = -2.0, z = 1.0
        torch.testing.assert_close(m.root_positions[1], torch.tensor([9.5, -2.0, 1.0], dtype=torch.float64))

    def test_up_guess_and_override(self, tmp_path):
        # the same skeleton standing along z
        text = TINY.replace("OFFSET 0.0 5.0 0.0", "OFFSET 0.0 0.0 5.0").replace("OFFSET 0.0 4.0 0.0", "OFFSET 0.0 0.0 4.0")
        text = text.replace("OFFSET 0.0 -4.0 0.0", "OFFSET 0.0 0.0 -4.0").replace("OFFSET 0.0 2.0 0.0", "OFFSET 0.0 0.0 2.0")
        text = text.replace("OFFSET 0.0 -4.0 0.5", "OFFSET 0.0 0.5 -4.0").replace("OFFSET 1.0 -1.0 0.0", "OFFSET 1.0 0.0 -1.0")
        p = _write(tmp_path, text)
        assert load_bvh(p).skeleton.up == "z"
        assert load_bvh(p, up="y").skeleton.up == "y"
        assert guess_up_axis(torch.tensor([[0, 0, 0], [5.0, 1.0, 0.5]])) == "y"
        with pytest.raises(ValueError, match="'up'"):
            load_bvh(p, up="x")

    def test_atomic_save(self, tmp_path):
        m = load_bvh(_write(tmp_path, TINY))
        dest = save_bvh(m, tmp_path / "keep.bvh")
        before = dest.read_text()
        bad = m.euler_deg.clone()
        bad[1, 0, 0] = math.nan
        broken = type(m)(m.skeleton, m.root_positions, bad, m.frame_time)
        with pytest.raises(ValueError, match="finite"):
            save_bvh(broken, dest)
        assert dest.read_text() == before
        assert sorted(os.listdir(tmp_path)) == ["keep.bvh", "tiny.bvh"]  # no temporary file left behind
        with pytest.raises(TypeError, match="'motion'"):
            save_bvh("not a motion", tmp_path / "x.bvh")


def _replace_line(text: str, lineno: int, new: str | None) -> str:
    lines = text.splitlines()
    if new is None:
        del lines[lineno - 1]
    else:
        lines[lineno - 1] = new
    return "\n".join(lines) + "\n"


MOTION_LINE = TINY_LINES.index("MOTION") + 1
MALFORMED = {
    # name: (text, expected line, words the message must contain)
    "truncated_motion": ("\n".join(TINY_LINES[:MOTION_LINE]) + "\n", MOTION_LINE, "Frames"),
    "truncated_rows": ("\n".join(TINY_LINES[:-1]) + "\n", MOTION_LINE + 1, "expected 3 frame rows"),
    "extra_rows": (TINY + TINY_LINES[-1] + "\n", MOTION_LINE + 1, "got 4"),
    "short_row": (_replace_line(TINY, ROW1 + 1, " ".join(TINY_LINES[ROW1].split()[:-1])), ROW1 + 1, "expected 13 values"),
    "long_row": (_replace_line(TINY, ROW1 + 2, TINY_LINES[ROW1 + 1] + " 1.0"), ROW1 + 2, "got 14"),
    "non_numeric": (_replace_line(TINY, ROW1 + 1, TINY_LINES[ROW1].replace("15.0", "1S.0")), ROW1 + 1, "'1S.0'"),
    "nan_value": (_replace_line(TINY, ROW1, TINY_LINES[ROW1 - 1].replace("9.0", "nan", 1)), ROW1, "finite"),
    "bad_frames_header": (TINY.replace("Frames: 3", "Frames: three"), MOTION_LINE + 1, "Frames"),
    "missing_frame_time": (TINY.replace("Frame Time: 0.04", "0.04"), MOTION_LINE + 2, "Frame Time"),
    "zero_frame_time": (TINY.replace("Frame Time: 0.04", "Frame Time: 0"), MOTION_LINE + 2, "positive Frame Time"),
    "missing_close_brace": (_replace_line(TINY, MOTION_LINE - 1, None), MOTION_LINE - 1, "end of the HIERARCHY"),
    "missing_open_brace": (_replace_line(TINY, _line_of(TINY, "JOINT Chest") + 1, None),
                           _line_of(TINY, "JOINT Chest") + 1, "'{'"),
    "extra_close_brace": (TINY.replace("MOTION", "}\nMOTION"), MOTION_LINE, "expected MOTION"),
    "duplicate_joint": (TINY.replace("JOINT LeftKnee", "JOINT Chest"), _line_of(TINY, "JOINT LeftKnee"), "'Chest'"),
    "unknown_channel": (TINY.replace("CHANNELS 1 Xrotation", "CHANNELS 1 Wrotation"),
                        _line_of(TINY, "CHANNELS 1 Xrotation"), "'Wrotation'"),
    "channel_count": (TINY.replace("CHANNELS 1 Xrotation", "CHANNELS x Xrotation"),
                      _line_of(TINY, "CHANNELS 1 Xrotation"), "channel count"),
    "bad_offset": (TINY.replace("OFFSET 0.0 4.0 0.0", "OFFSET 0.0 four 0.0"), _line_of(TINY, "OFFSET 0.0 4.0 0.0"), "'four'"),
    "no_hierarchy": (TINY.replace("HIERARCHY", "HIERARCHIE"), 1, "HIERARCHY"),
    "no_motion": (TINY.replace("MOTION", "MOTON"), None, "MOTION"),
    "joint_position_channels": (TINY.replace("CHANNELS 1 Xrotation", "CHANNELS 1 Xposition"),
                                _line_of(TINY, "CHANNELS 1 Xrotation"), "'LeftKnee'"),
    "root_without_positions": (TINY.replace("CHANNELS 6 Xposition Yposition Zposition", "CHANNELS 3"), 5, "Xposition"),
    "empty": ("", 1, "empty"),
}


class TestMalformed:
    @pytest.mark.parametrize("case", sorted(MALFORMED))
    def test_exception(self, case, tmp_path):
        text, line, words = MALFORMED[case]
        path = _write(tmp_path, text, f"{case}.bvh")
        with pytest.raises(BVHError) as info:
            load_bvh(path)
        msg = str(info.value)
        assert str(path) in msg and words in msg, msg
        if line is not None:
            assert f"{path}:{line}: " in msg, msg
            assert info.value.line == line

    def test_missing_file(self, tmp_path):
        with pytest.raises(FileNotFoundError):
            load_bvh(tmp_path / "nope.bvh")


# (joints, frames, fps, metres per file unit) from ../shared/data/SOURCES.md
REAL = {
    "cmu_131_03_start_hop_stop.bvh": (31, 1102, 120.0, 0.056444),
    "cmu_141_16_wave_hello.bvh": (31, 299, 120.0, 0.056444),
    "cmu_walk_trial_unidentified.bvh": (31, 344, 120.0, 0.056444),
    "sfu_0005_Walking001.bvh": (25, 270, 120.0, 0.0254),
    "games105_walk_forward.bvh": (20, 100, 100.0, 1.0),
    "games105_run_forward.bvh": (20, 45, 60.0, 1.0),
    "games105_idle.bvh": (20, 200, 60.0, 1.0),
}


class TestRealFiles:
    @pytest.mark.parametrize("fname", sorted(REAL))
    def test_load_round_trip_fk(self, fname, shared_data, tmp_path):
        joints, frames, fps, metres = REAL[fname]
        m = load_bvh(shared_data / "mocap" / fname)
        assert m.skeleton.num_joints == joints and m.num_frames == frames
        assert m.fps == pytest.approx(fps, rel=1e-4)
        assert m.skeleton.up == "y"
        # round trip: hierarchy identical, angles equal to printed precision
        m2 = load_bvh(save_bvh(m, tmp_path / fname))
        assert m2.skeleton == m.skeleton and m2.frame_time == m.frame_time
        assert (m2.euler_deg - m.euler_deg).abs().max() <= 5e-7
        assert (m2.root_positions - m.root_positions).abs().max() <= 5e-7
        # FK plausible in metres: rest height of a person (joints only: no head top, no soles), standing
        # figure heights, root at hip height, nothing deep under the floor
        assert 1.25 <= m.skeleton.height() * metres <= 1.95
        pts = torch.cat((m.joint_positions(), m.end_site_positions()), dim=1)[..., 1] * metres  # [T, N]
        per_frame = pts.max(dim=1).values - pts.min(dim=1).values
        assert 1.1 <= float(per_frame.median()) <= 1.95
        assert 0.6 <= float(m.root_positions[:, 1].median()) * metres <= 1.2
        assert float(pts.min()) > -0.1

    def test_cmu_3dsmax_mixed_orders(self, shared_data):
        sk = load_bvh(shared_data / "mocap" / "cmu_131_03_start_hop_stop.bvh").skeleton
        assert set(sk.rotation_orders) == {"ZYX", "ZXY"} and sk.rotation_orders.count("ZXY") == 12
        assert sk.rotation_orders[sk.index("LeftShoulder")] == "ZXY"
        assert sk.rotation_orders[sk.index("LeftHip")] == "ZYX"

    def test_joint_order_by_name(self, shared_data):
        walk = load_bvh(shared_data / "mocap" / "games105_walk_forward.bvh").skeleton
        run = load_bvh(shared_data / "mocap" / "games105_run_forward.bvh").skeleton
        assert set(walk.joint_names) == set(run.joint_names) and walk.joint_names != run.joint_names
        for name in walk.joint_names:
            a, b = walk.index(name), run.index(name)
            pa, pb = walk.parents[a], run.parents[b]
            assert (pa < 0 and pb < 0) or walk.joint_names[pa] == run.joint_names[pb]
            torch.testing.assert_close(walk.offsets[a], run.offsets[b], atol=1e-3, rtol=0)


def test_save_non_depth_first_skeleton_round_trips(tmp_path):
    """Regression: MOTION columns must follow the HIERARCHY's depth-first order, not the joint index order
    (the DeepMimic humanoid lists right_hip before the chest's children are done)."""
    from torchsil.mocap.deepmimic import load_deepmimic
    from torchsil.mocap.bvh import load_bvh, save_bvh
    m = load_deepmimic("humanoid3d_walk")
    back = load_bvh(save_bvh(m, tmp_path / "dm.bvh"))
    assert sorted(back.skeleton.joint_names) == sorted(m.skeleton.joint_names)
    pos_a, pos_b = m.joint_positions(), back.joint_positions()
    for j, name in enumerate(m.skeleton.joint_names):
        k = back.skeleton.joint_names.index(name)
        n = len(m.skeleton.rotation_orders[j])
        assert torch.allclose(back.euler_deg[:, k, :n], m.euler_deg[:, j, :n], atol=1e-5), name
        assert torch.allclose(pos_b[:, k], pos_a[:, j], atol=1e-5), name
