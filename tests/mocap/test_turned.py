"""Motion.turned and the ':turnD' spec suffix: a motion made to walk along a curve."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.mocap.rotations import heading_tilt
from torchsil.mocap.sources import MAX_TURN_DEG_PER_S, load_motion, parse_spec, parse_turn


def _wrap(d):
    return (d + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def walk():
    return load_motion("walker/0walk_forward:x2")


@pytest.mark.parametrize("rate", [90.0, -45.0, 400.0])
def test_heading_ramps_by_the_rate_and_the_body_pose_is_kept(walk, rate):
    turned = walk.turned(rate)
    up = walk.skeleton.up
    th0, tilt0 = heading_tilt(walk.local_rotations()[:, 0], up)
    th1, tilt1 = heading_tilt(turned.local_rotations()[:, 0], up)
    t = torch.arange(walk.num_frames, dtype=th0.dtype) * walk.frame_time
    assert _wrap(th1 - th0 - rate * t).abs().max() < 1e-6
    assert (tilt1 - tilt0).abs().max() < 1e-6  # the root's tilt is not changed
    assert torch.equal(turned.euler_deg[:, 1:], walk.euler_deg[:, 1:])  # nor any joint below the root
    # joint positions relative to the root, seen in the root's own frame, are the recorded ones
    def body(m):
        p = m.joint_positions()
        R = m.local_rotations()[:, 0]
        return ((p - p[:, :1]) @ R)  # R^T (p - root) per frame
    assert (body(turned) - body(walk)).abs().max() < 1e-6


def test_ground_path_bends_heights_and_step_lengths_stay(walk):
    turned = walk.turned(60.0)
    ui = {"x": 0, "y": 1, "z": 2}[walk.skeleton.up]
    assert torch.equal(turned.root_positions[:, ui], walk.root_positions[:, ui])
    assert torch.equal(turned.root_positions[0], walk.root_positions[0])
    g0, g1 = walk.root_positions.clone(), turned.root_positions.clone()
    g0[:, ui] = 0
    g1[:, ui] = 0
    assert (g1.diff(dim=0).norm(dim=1) - g0.diff(dim=0).norm(dim=1)).abs().max() < 1e-9
    # a loop: 60 deg/s over the clip's duration turns the displacement direction by that much
    d0, d1 = g0[-1] - g0[-2], g1[-1] - g1[-2]
    axes = [i for i in range(3) if i != ui]
    a0 = math.degrees(math.atan2(float(d0[axes[0]]), float(d0[axes[1]])))
    a1 = math.degrees(math.atan2(float(d1[axes[0]]), float(d1[axes[1]])))
    expect = 60.0 * (walk.num_frames - 1) * walk.frame_time
    assert abs(_wrap(abs(a1 - a0) - expect)) < 1e-6 or abs(_wrap(abs(a1 - a0) + expect)) < 1e-6


def test_zero_is_an_unchanged_copy_and_bad_rates_are_named(walk):
    same = walk.turned(0)
    assert torch.equal(same.euler_deg, walk.euler_deg) and same.euler_deg is not walk.euler_deg
    with pytest.raises(ValueError, match="'deg_per_s'"):
        walk.turned(float("nan"))
    with pytest.raises(TypeError, match="'deg_per_s'"):
        walk.turned("fast")


def test_spec_suffix():
    assert parse_turn("walk.bvh:x3:turn12.5") == ("walk.bvh:x3", 12.5)
    assert parse_turn("walk.bvh:turn-30") == ("walk.bvh", -30.0)
    assert parse_turn("walk.bvh") == ("walk.bvh", 0.0)
    assert parse_spec("walker/turn_left0:x3:turn10") == ("walker/turn_left0", 3)
    with pytest.raises(ValueError, match="turn rate"):
        parse_turn(f"walk.bvh:turn{MAX_TURN_DEG_PER_S * 2:g}")
    a = load_motion("walker/0walk_forward:x2:turn90")
    b = load_motion("walker/0walk_forward:x2").turned(90.0)
    assert a.num_frames == b.num_frames
    assert (a.root_positions - b.root_positions).abs().max() < 1e-6
