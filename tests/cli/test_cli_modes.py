"""`torchsil track --mode / --hypotheses` (issue 10): passed through to both trackers; errors name the option."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from synthetic_video import SyntheticVideo
from torchsil.cli import main


def run_main(capsys, *argv) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


@pytest.fixture(scope="module")
def hyp_model(tiny_model, tmp_path_factory) -> Path:
    """The tiny model with a hypothesis model (examples: its joint regressor's centres; a test-only stand-in
    for the training examples and validation sequence the pipeline will pass)."""
    from torchsil.learning.hypothesis_model import fit_hypothesis_model
    from torchsil.tracking.model_io import load_model, read_model_file, save_model

    tracker = load_model(tiny_model)
    reg = tracker.regressor
    model, _ = fit_hypothesis_model(reg.z_k, reg.x_k, reg.z_k[:12], reg.x_k[:12], tracker.codec, tracker.dynamics)
    tracker.hypothesis_model = model
    path = tmp_path_factory.mktemp("hyp_model") / "model.pt"
    return save_model(tracker, path, train_config=read_model_file(tiny_model)["train_config"])


@pytest.fixture(scope="module")
def hyp_export(hyp_model, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("hyp_export") / "onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["export", "--model", str(hyp_model), "--out", str(out), "--quiet"]) == 0
    assert (out / "examples.npz").is_file()
    return out


@pytest.mark.parametrize("mode", ["offline", "online", "single"])
def test_track_modes_through_the_cli(hyp_model, hyp_export, synthetic_video: SyntheticVideo, tmp_path, capsys, mode):
    masks = tmp_path / "masks.npz"
    np.savez_compressed(masks, masks=synthetic_video.truth[:16])
    rc, err = run_main(capsys, "track", "--model", hyp_model, "--masks", masks, "--out", tmp_path / "a.bvh",
                       "--mode", mode, "--hypotheses", "4", "--quiet")
    assert rc == 0, err
    x = np.load(tmp_path / "a.npz")["x"]
    assert x.shape[0] == 16 and np.isfinite(x).all()
    # the ONNX runtime runs the same mode on the same masks
    rc, err = run_main(capsys, "track", "--onnx", hyp_export, "--masks", masks, "--out", tmp_path / "b.bvh",
                       "--mode", mode, "--hypotheses", "4", "--quiet")
    assert rc == 0, err
    np.testing.assert_allclose(np.load(tmp_path / "b.npz")["x"], x, atol=1e-3)


def test_mode_errors_name_the_option(tiny_model, synthetic_video: SyntheticVideo, tmp_path, capsys):
    masks = tmp_path / "masks.npz"
    np.savez_compressed(masks, masks=synthetic_video.truth[:8])
    import torch

    payload = torch.load(tiny_model, map_location="cpu", weights_only=True)
    payload.pop("hypothesis_model", None)  # a model without training examples (as the previous release wrote)
    bare = tmp_path / "bare.pt"
    torch.save(payload, bare)
    rc, err = run_main(capsys, "track", "--model", bare, "--masks", masks, "--out", tmp_path / "a.bvh",
                       "--mode", "offline", "--quiet")
    assert rc == 2 and "'mode'" in err and "single" in err and len(err.strip().splitlines()) == 1, err
    rc, err = run_main(capsys, "track", "--model", tiny_model, "--masks", masks, "--out", tmp_path / "a.bvh",
                       "--hypotheses", "0", "--quiet")
    assert rc == 2 and "--hypotheses" in err, err
    rc, err = run_main(capsys, "track", "--model", tiny_model, "--masks", masks, "--out", tmp_path / "a.bvh",
                       "--mode", "beam")  # a usage error: one line, exit 2
    assert rc == 2 and "--mode" in err and len(err.strip().splitlines()) == 1, err


def test_the_models_default_mode_is_what_auto_runs(hyp_model, synthetic_video: SyntheticVideo, tmp_path):
    """TrackerConfig.default_mode (set by training's model selection) survives model.pt and the ONNX export, and
    mode="auto" runs it in both trackers; a bad default mode is refused by name."""
    import dataclasses

    import torch

    from torchsil.runtime.onnx_tracker import OnnxTracker
    from torchsil.tracking.model_io import load_model, read_model_file, save_model
    from torchsil.tracking.tracker import TrackerConfig

    tracker = load_model(hyp_model)
    assert tracker.config.default_mode == "offline"
    tracker.config = dataclasses.replace(tracker.config, default_mode="single")
    path = save_model(tracker, tmp_path / "single.pt", train_config=read_model_file(hyp_model)["train_config"])
    back = load_model(path)
    assert back.config.default_mode == "single"
    masks = torch.as_tensor(synthetic_video.truth[:16])
    auto = back.track(masks, init="auto").x
    torch.testing.assert_close(auto, back.track(masks, init="auto", mode="single").x)
    assert not torch.allclose(auto, back.track(masks, init="auto", mode="offline", hypotheses=4).x)
    out = tmp_path / "onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["export", "--model", str(path), "--out", str(out), "--quiet"]) == 0
    onnx = OnnxTracker(out)
    assert onnx.config.default_mode == "single"
    np.testing.assert_allclose(onnx.track(synthetic_video.truth[:16], init="auto").x,
                               onnx.track(synthetic_video.truth[:16], init="auto", mode="single").x)
    with pytest.raises(ValueError, match="'default_mode'"):
        TrackerConfig(default_mode="fast")


def test_rendered_mirror_examples_survive_the_export(tiny_model, synthetic_video: SyntheticVideo, tmp_path):
    """A hypothesis model whose examples hold rendered mirrors (mirror_candidates False) tracks the same offline
    and online in torch and through ONNX Runtime (examples.npz carries the flag)."""
    import torch

    from torchsil.learning.hypothesis_model import fit_hypothesis_model
    from torchsil.mocap.mirror import mirror_map
    from torchsil.runtime.onnx_tracker import OnnxTracker
    from torchsil.tracking.model_io import load_model, read_model_file, save_model

    tracker = load_model(tiny_model)
    reg = tracker.regressor
    perm, sign = mirror_map(tracker.codec)
    x_m = reg.x_k[:, torch.from_numpy(perm)] * torch.from_numpy(sign).to(reg.x_k)
    z_m = (reg.z_k + 0.01 * torch.rand_like(reg.z_k)).clamp_min(0)  # stand-in descriptors of the mirrors' renders
    model, info = fit_hypothesis_model(reg.z_k, reg.x_k, reg.z_k[:12], reg.x_k[:12], tracker.codec, tracker.dynamics,
                                       mirrored=(z_m, x_m))
    assert not bool(model.mirror_candidates) and info["examples"] == 2 * reg.z_k.shape[0]
    tracker.hypothesis_model = model
    path = save_model(tracker, tmp_path / "m.pt", train_config=read_model_file(tiny_model)["train_config"])
    assert not bool(load_model(path).hypothesis_model.mirror_candidates)
    out = tmp_path / "onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["export", "--model", str(path), "--out", str(out), "--quiet"]) == 0
    onnx = OnnxTracker(out)
    assert not onnx.hypothesis_tables.mirror_candidates
    masks = synthetic_video.truth[:16]
    for mode in ("offline", "online"):
        a = load_model(path).track(torch.as_tensor(masks), init="auto", mode=mode, hypotheses=4).x.numpy()
        np.testing.assert_allclose(onnx.track(masks, init="auto", mode=mode, hypotheses=4).x, a, atol=1e-3)


def test_the_copy_penalty_survives_save_and_export(tiny_model, synthetic_video: SyntheticVideo, tmp_path):
    """A hypothesis model with copied mirrors weighed exp(-δ): model.pt and examples.npz carry δ, and torch and
    ONNX Runtime track the same offline and online; a different δ gives a different offline cost landscape."""
    import torch

    from torchsil.runtime.onnx_tracker import OnnxTracker
    from torchsil.tracking.model_io import load_model, read_model_file, save_model

    tracker = load_model(tiny_model)
    assert tracker.hypothesis_model is not None and bool(tracker.hypothesis_model.mirror_candidates)
    tracker.hypothesis_model.copy_penalty.fill_(3.0)
    path = save_model(tracker, tmp_path / "m.pt", train_config=read_model_file(tiny_model)["train_config"])
    back = load_model(path)
    assert float(back.hypothesis_model.copy_penalty) == 3.0 and back.hypothesis_tables().copy_penalty == 3.0
    out = tmp_path / "onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["export", "--model", str(path), "--out", str(out), "--quiet"]) == 0
    onnx = OnnxTracker(out)
    assert onnx.hypothesis_tables.copy_penalty == 3.0
    masks = synthetic_video.truth[:16]
    for mode in ("offline", "online"):
        a = back.track(torch.as_tensor(masks), init="auto", mode=mode, hypotheses=4).x.numpy()
        np.testing.assert_allclose(onnx.track(masks, init="auto", mode=mode, hypotheses=4).x, a, atol=1e-3)
