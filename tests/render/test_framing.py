"""The training framing (torchsil.render.framing): measured on the mean pose as training renders it, stored in
model.pt and meta.json, read back by every consumer; `track` never renders to find it."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from torchsil.cli import main
from torchsil.render.framing import mean_pose, training_framing
from torchsil.runtime.framing import Framing, FramingError
from torchsil.tracking.model_io import ModelFormatError, load_model, read_model_file, training_camera


def test_training_framing_matches_training_renders(tiny_model):
    """The mean-pose framing is within a pixel or two of the median framing of training renders."""
    from torchsil.mocap.deepmimic import load_deepmimic
    from torchsil.render.dataset import SequenceSpec, build_silhouette_set
    from torchsil.runtime.framing import measure_framing

    payload = read_model_file(tiny_model)
    codec = load_model(tiny_model).codec
    camera = training_camera(payload)
    fr = training_framing(codec, camera)
    walk = load_deepmimic("humanoid3d_walk")
    specs = [SequenceSpec(walk, az) for az in (0.0, 90.0, 180.0, 270.0)]
    rendered = build_silhouette_set(specs, codec, camera=camera, use_cache=False, progress=False)
    ref = measure_framing(rendered.masks.numpy())
    size = camera.image_size[0]
    assert fr.size == size == ref.size
    assert abs(fr.fill - ref.fill) * size <= 3.0
    assert abs(fr.centre_u - ref.centre_u) * size <= 2.0 and abs(fr.centre_v - ref.centre_v) * size <= 2.0


def test_mean_pose_is_the_codec_means(tiny_model):
    codec = load_model(tiny_model).codec
    x = mean_pose(codec)
    assert x.shape == (1, codec.dim) and x.dtype == torch.float64
    assert x[0, :4].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert [x[0, 4 + k].item() for k in range(len(codec.channels))] == \
        [codec.defaults[j, c].item() for j, c in codec.channels]


def test_model_and_export_store_the_framing(tiny_model, tiny_export):
    """Training measured the framing once: model.pt holds it, load_model and the export's meta.json give it back."""
    payload = read_model_file(tiny_model)
    want = training_framing(load_model(tiny_model).codec, training_camera(payload))
    assert Framing.from_json(payload["framing"]) == want
    assert load_model(tiny_model).framing == want
    meta = json.loads((tiny_export / "meta.json").read_text())
    assert Framing.from_json(meta["framing"]) == want and meta["image_size"] == want.size
    from torchsil.runtime import OnnxTracker

    assert OnnxTracker(tiny_export).framing == want


def test_track_never_renders_to_find_the_framing(tiny_model, tiny_export, tmp_path, monkeypatch, capsys):
    """Every way of measuring a framing is made to fail: `track` (torch and ONNX) still runs on the stored one."""
    import torchsil.render.dataset as dataset
    import torchsil.render.framing as render_framing
    import torchsil.runtime.framing as runtime_framing

    model = load_model(tiny_model)
    assert model.framing is not None
    masks = np.zeros((12, 90, 160), bool)
    masks[:, 10:80, 70:95] = True  # a standing block, enough to track
    np.savez(tmp_path / "m.npz", masks=masks)

    def refuse(*args, **kwargs):
        raise AssertionError("track rendered or measured a framing")

    for module, name in ((dataset, "build_silhouette_set"), (render_framing, "training_framing"),
                         (render_framing, "build_silhouette_set"), (runtime_framing, "measure_framing")):
        if hasattr(module, name):
            monkeypatch.setattr(module, name, refuse)
    for flags in (["--model", tiny_model], ["--onnx", tiny_export]):
        out = tmp_path / f"t{len(flags[0])}.bvh"
        rc = main(["track", *map(str, flags), "--masks", str(tmp_path / "m.npz"), "--out", str(out), "--quiet"])
        assert rc == 0, capsys.readouterr().err
        assert out.is_file()


def test_older_model_without_framing_gets_it_measured_once(tiny_model, tmp_path):
    payload = read_model_file(tiny_model)
    old = {k: v for k, v in payload.items() if k != "framing"}
    torch.save(old, tmp_path / "old.pt")
    with pytest.warns(UserWarning, match="stores no training framing"):
        tracker = load_model(tmp_path / "old.pt")
    assert tracker.framing == load_model(tiny_model).framing


@pytest.mark.parametrize("framing, needle", [
    ({"fill": 0.8, "centre_u": 0.5, "centre_v": 0.5}, "'size'"),
    ({"fill": 0.0, "centre_u": 0.5, "centre_v": 0.5, "size": 128}, "'fill'"),
    ({"fill": 0.8, "centre_u": float("nan"), "centre_v": 0.5, "size": 128}, "'centre_u'"),
    ({"fill": 0.8, "centre_u": 0.5, "centre_v": 1.5, "size": 128}, "'centre_v'"),
    ({"fill": 0.8, "centre_u": 0.5, "centre_v": 0.5, "size": 4}, "'size'"),
    ({"fill": 0.8, "centre_u": 0.5, "centre_v": 0.5, "size": 12.5}, "'size'"),
    ([0.8, 0.5, 0.5], "must be a dict"),
])
def test_damaged_stored_framing_is_named(tiny_model, tmp_path, framing, needle):
    with pytest.raises(FramingError, match=needle):
        Framing.from_json(framing)
    payload = {**read_model_file(tiny_model), "framing": framing}
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ModelFormatError, match=needle):
        load_model(tmp_path / "bad.pt")


def test_damaged_export_framing_is_refused(tiny_export, tmp_path):
    import shutil

    from torchsil.runtime import OnnxTracker, RuntimeFormatError

    bad = tmp_path / "bad"
    shutil.copytree(tiny_export, bad)
    meta = json.loads((bad / "meta.json").read_text())
    meta["framing"]["fill"] = 2.0
    (bad / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(RuntimeFormatError, match="'fill'"):
        OnnxTracker(bad)
    meta["framing"] = {k: v for k, v in meta["framing"].items() if k != "size"}
    meta["framing"]["fill"] = 0.8
    (bad / "meta.json").write_text(json.dumps(meta))
    assert OnnxTracker(bad).framing.size == meta["image_size"]  # an older export: the side in "image_size"
    meta["image_size"] = 64
    meta["framing"]["size"] = 96
    (bad / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(RuntimeFormatError, match="image_size"):
        OnnxTracker(bad)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert Framing.from_json(Framing(0.7, 0.4, 0.6, 64).to_json()) == Framing(0.7, 0.4, 0.6, 64)
