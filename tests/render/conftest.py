"""Shared fixtures of the render tests: the benchmark scripts some of them test, loaded by path."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from torchsil.mocap.sources import load_motion

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def load_benchmark(name: str):
    """``benchmarks/<name>.py`` as a module (the folder on ``sys.path``, for the scripts' own imports)."""
    if str(BENCHMARKS) not in sys.path:
        sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def walk():
    """The DeepMimic walk at 30 fps."""
    return load_motion("humanoid3d_walk", fps=30.0)


@pytest.fixture(scope="session")
def benchmark_module():
    """:func:`load_benchmark`, for tests that check a benchmark script's helpers."""
    return load_benchmark
