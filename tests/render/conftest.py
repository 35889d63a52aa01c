"""Shared fixtures of the render tests."""
from __future__ import annotations

import pytest

from torchsil.mocap.sources import load_motion


@pytest.fixture(scope="module")
def walk():
    """The DeepMimic walk at 30 fps."""
    return load_motion("humanoid3d_walk", fps=30.0)
