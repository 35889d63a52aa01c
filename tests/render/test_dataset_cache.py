"""The render cache: a corrupt cache file warns, naming the file, and is rebuilt (issue 13)."""
from __future__ import annotations

import warnings

import pytest
import torch

from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.mocap.pose import PoseCodec
from torchsil.render import dataset as D
from torchsil.render.camera import Camera

CAM = Camera(image_size=(48, 48))


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_corrupt_cache_is_rebuilt(tmp_path, damage):
    m = load_deepmimic("humanoid3d_walk")
    m = m.slice(0, 6)
    codec = PoseCodec.from_motions([m])
    specs = [D.SequenceSpec(m, 30.0)]
    kw = dict(camera=CAM, n_points=32, cache_dir=tmp_path, progress=False)
    first = D.build_silhouette_set(specs, codec, **kw)
    (path,) = list(tmp_path.iterdir())
    data = path.read_bytes()
    path.write_bytes({"truncate": data[: len(data) // 2], "garbage": b"not an npz at all" * 10, "empty": b""}[damage])
    with pytest.warns(RuntimeWarning, match=path.name):
        again = D.build_silhouette_set(specs, codec, **kw)
    assert torch.equal(again.masks, first.masks) and torch.equal(again.x, first.x)
    # rewritten: the next load reads it without a warning
    assert path.is_file() and path.stat().st_size == len(data)

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        third = D.build_silhouette_set(specs, codec, **kw)
    assert torch.equal(third.points, first.points)
