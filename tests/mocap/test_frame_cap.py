"""The frame cap (MAX_MOTION_FRAMES) on Motion.resample, Motion.repeat, load_deepmimic(repeat=) and ':xN' specs.

Each test that can be run at the real cap does so (the error comes before anything is allocated); the tests of
the exact bound lower the cap with monkeypatch so that the motion at the bound stays small.
"""
from __future__ import annotations

import math

import pytest
import torch

import torchsil.mocap.motion as motion_module
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.mocap.motion import Motion
from torchsil.mocap.skeleton import Skeleton
from torchsil.mocap.sources import MAX_RESAMPLED_FRAMES, load_motion, parse_spec
from torchsil.runtime.conventions import MAX_MOTION_FRAMES


def _loop(T: int = 11) -> Motion:
    sk = Skeleton(("root", "leg"), (-1, 0), torch.tensor([[0, 0, 0], [0, -1.0, 0]], dtype=torch.float64),
                  ("YXZ", "X"), {1: torch.tensor([0, -1.0, 0], dtype=torch.float64)})
    t = torch.linspace(0, 1, T, dtype=torch.float64)
    e = torch.stack((torch.stack((20.0 * t, 0 * t, 0 * t), -1),
                     torch.stack((20 * torch.sin(2 * math.pi * t), 0 * t, 0 * t), -1)), dim=1)
    root = torch.stack((t, 0.9 + 0 * t, 0 * t), -1)
    return Motion(sk, root, e, 0.1, name="loop", loop=True)


def test_one_constant():
    assert MAX_RESAMPLED_FRAMES == MAX_MOTION_FRAMES == motion_module.MAX_MOTION_FRAMES


class TestResampleCap:
    def test_exception_real_cap(self):
        m = _loop()  # 1 s long
        with pytest.raises(ValueError, match=r"'fps'.*MAX_MOTION_FRAMES = 200000"):
            m.resample(float(MAX_MOTION_FRAMES))  # 200001 frames
        with pytest.raises(ValueError, match="'fps'"):
            m.resample(float("inf"))

    def test_bound(self, monkeypatch):
        monkeypatch.setattr(motion_module, "MAX_MOTION_FRAMES", 21)
        m = _loop()
        assert m.resample(20.0).num_frames == 21  # at the cap: allowed
        with pytest.raises(ValueError, match=r"'fps' = 21 .* 22 frames"):
            m.resample(21.0)


class TestRepeatCap:
    def test_exception_real_cap(self):
        m = _loop()
        n = (MAX_MOTION_FRAMES - 1) // 10 + 1  # one cycle too many for a 11-frame clip
        with pytest.raises(ValueError, match=rf"'n' = {n} .*at most {n - 1} cycles"):
            m.repeat(n)

    def test_bound(self, monkeypatch):
        monkeypatch.setattr(motion_module, "MAX_MOTION_FRAMES", 31)
        m = _loop()
        assert m.repeat(3).num_frames == 31
        with pytest.raises(ValueError, match="'n' = 4"):
            m.repeat(4)


class TestDeepMimicRepeatCap:
    def test_exception(self):
        with pytest.raises(ValueError, match="'repeat'"):  # above the cap: refused before the file is read
            load_deepmimic("no/such/clip", repeat=MAX_MOTION_FRAMES + 1)
        with pytest.raises(ValueError, match=r"'repeat' = 200000 .*MAX_MOTION_FRAMES"):
            load_deepmimic("walker/turn_left0", repeat=MAX_MOTION_FRAMES)

    def test_spec(self):
        with pytest.raises(ValueError, match=r"':x' must be at most MAX_MOTION_FRAMES = 200000, got 200001"):
            parse_spec(f"walker/turn_left0:x{MAX_MOTION_FRAMES + 1}")
        with pytest.raises(ValueError, match="':x' must be at most"):
            parse_spec("walker/turn_left0:x" + "9" * 40)
        assert parse_spec(f"walker/turn_left0:x{MAX_MOTION_FRAMES}") == ("walker/turn_left0", MAX_MOTION_FRAMES)
        with pytest.raises(ValueError, match="'repeat' = 100000"):
            load_motion("walker/turn_left0:x100000", fps=None)
