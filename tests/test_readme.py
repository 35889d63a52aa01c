"""The README's API tour (its ```python blocks) runs as written, in order, in one namespace.

The tour names a few things it does not build (a BVH file, a trained model, an export, a regression problem,
the two previous poses): the prelude below provides them, small, from the tiny-training fixture.
"""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


# the tour's sizes are the real ones (12 gait cycles, k = 100 centres); the test runs it at a tenth of the cost
SMALLER = {"repeat=12": "repeat=1", "k=100": "k=16", "x[:300]": "x[:25]", "x[300:]": "x[25:]", "z[:300]": "z[:25]",
           "z[300:]": "z[25:]"}


def readme_blocks() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", (REPO / "README.md").read_text(), flags=re.S | re.M)


def test_readme_has_a_tour():
    blocks = readme_blocks()
    assert len(blocks) >= 2 and "torchsil" in blocks[0]


@pytest.mark.slow
def test_readme_tour_runs(tiny_model, tiny_export, tmp_path, monkeypatch):
    import torch

    from torchsil.mocap.bvh import save_bvh
    from torchsil.mocap.deepmimic import load_deepmimic
    from torchsil.tracking.model_io import load_model

    monkeypatch.chdir(tmp_path)
    save_bvh(load_deepmimic("humanoid3d_walk"), tmp_path / "walk.bvh")
    (tmp_path / "runs" / "default").mkdir(parents=True)
    shutil.copy(tiny_model, tmp_path / "runs" / "default" / "model.pt")
    (tmp_path / "exports").mkdir()
    shutil.copytree(tiny_export, tmp_path / "exports" / "default")
    tracker = load_model(tiny_model)
    m, d = tracker.pose_dim, tracker.regressor.obs_dim
    g = torch.Generator().manual_seed(0)
    namespace = {
        "Phi": torch.rand(60, 12, generator=g, dtype=torch.float64),  # a small regression problem
        "Y": torch.randn(60, 3, generator=g, dtype=torch.float64),
        "X": torch.randn(60, 2, generator=g, dtype=torch.float64),
        "x_prev": torch.zeros(1, m), "x_prev2": torch.zeros(1, m), "z_t": torch.rand(1, d, generator=g),
    }
    for k, block in enumerate(readme_blocks()):
        if k == 0:
            for big, small in SMALLER.items():
                assert big in block, f"the README tour changed: update SMALLER ({big!r} not found)"
                block = block.replace(big, small)
        exec(compile(block, f"README.md python block {k + 1}", "exec"), namespace)
    assert (tmp_path / "tracked.bvh").is_file()
    assert namespace["res"].x.shape[0] == namespace["masks"].shape[0]
