"""Every module under torchsil/runtime/ imports in a fresh interpreter where torch and kornia cannot be imported.

The modules are discovered with pkgutil, so a module added later is covered without editing this test."""
from __future__ import annotations

import os
import pkgutil
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RUNTIME = REPO / "torchsil" / "runtime"


def _runtime_modules() -> list[str]:
    return ["torchsil.runtime"] + [f"torchsil.runtime.{m.name}" for m in pkgutil.walk_packages([str(RUNTIME)])]


def test_discovery_finds_the_runtime_modules():
    names = _runtime_modules()
    for expected in ("conventions", "rotations", "pose", "sequence", "onnx_tracker", "checks", "outline"):
        assert f"torchsil.runtime.{expected}" in names


def test_every_runtime_module_imports_with_torch_blocked():
    code = textwrap.dedent(f"""
        import importlib, sys
        sys.modules["torch"] = None   # any `import torch` (even lazy, even inside a dependency) now fails
        sys.modules["kornia"] = None
        failed = []
        for name in {_runtime_modules()!r}:
            try:
                importlib.import_module(name)
            except ImportError as e:
                failed.append(f"{{name}}: {{e}}")
        import torchsil.runtime as rt
        for name in rt.__all__:  # the lazy re-exports resolve too
            getattr(rt, name)
        leaked = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "kornia") and sys.modules[m] is not None)
        assert not failed and not leaked, (failed, leaked)
        print("ok", len({_runtime_modules()!r}))
    """)
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO)
    assert proc.returncode == 0 and proc.stdout.startswith("ok"), proc.stdout + proc.stderr
