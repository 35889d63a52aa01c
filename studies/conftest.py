"""Shared fixtures of the studies' tests (``studies/<study>/test_*.py``; pytest puts each test's folder on the path,
so a test imports its study's modules by name, as the study's scripts import each other)."""
from __future__ import annotations

import pytest

from torchsil.mocap.sources import load_motion


@pytest.fixture(scope="module")
def walk():
    """The DeepMimic walk at 30 fps."""
    return load_motion("humanoid3d_walk", fps=30.0)
