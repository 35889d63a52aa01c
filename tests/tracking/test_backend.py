"""The two TrackBackends behind `torchsil track`: the torch Tracker and the ONNX Runtime export, one interface
(describe, track, decode, reproject), each against the tracker it wraps and against each other."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchsil.mocap.bvh import save_bvh
from torchsil.runtime import OnnxTracker
from torchsil.runtime.backend import OnnxBackend, TrackBackend, x_names
from torchsil.runtime.bvh import write_bvh
from torchsil.tracking.backend import TorchBackend
from torchsil.tracking.model_io import load_model, read_model_file, training_camera


@pytest.fixture(scope="module")
def backends(tiny_model, tiny_export):
    tracker = load_model(tiny_model)
    torch_backend = TorchBackend(tracker, training_camera(read_model_file(tiny_model)))
    return torch_backend, OnnxBackend(OnnxTracker(tiny_export))


@pytest.fixture(scope="module")
def silhouettes(tiny_model):
    """The tiny model's own walk rendered and framed as a video's silhouettes would be."""
    from torchsil.mocap.deepmimic import load_deepmimic
    from torchsil.tracking.quality import render_poses

    tracker = load_model(tiny_model)
    x = tracker.codec.encode(load_deepmimic("humanoid3d_walk"))[:24]
    size = tracker.framing.size
    rendered = render_poses(tracker, x, image_size=(size, size)).numpy()
    return tracker.framing.normalise(rendered), x


def test_both_implement_the_interface(backends):
    for b in backends:
        assert isinstance(b, TrackBackend)
    t, o = backends
    assert t.framing == o.framing and t.pose_dim == o.pose_dim and t.angle_names == o.angle_names
    assert t.activity_floor == pytest.approx(o.activity_floor)
    assert x_names(t.angle_names)[:2] == ["heading_cos", "heading_sin"] and len(x_names(t.angle_names)) == t.pose_dim


def test_track_is_the_wrapped_trackers(backends, silhouettes, tiny_model, tiny_export):
    t, o = backends
    norm, _ = silhouettes
    got = t.track(norm, "auto", mode="offline", hypotheses=5)
    ref = load_model(tiny_model).track(norm, "auto", mode="offline", hypotheses=5)
    assert np.array_equal(got.x, ref.x.double().numpy()) and got.start_frame == int(ref.start_frame)
    assert np.array_equal(got.coasted, ref.coasted.numpy()) and got.x.dtype == np.float64
    got_o = o.track(norm, "auto", mode="offline", hypotheses=5)
    ref_o = OnnxTracker(tiny_export).track(norm, "auto", mode="offline", hypotheses=5)
    assert np.array_equal(got_o.x, np.asarray(ref_o.x, np.float64))
    assert np.array_equal(got_o.activity, np.asarray(ref_o.activity, np.float64))


def test_describe_agrees(backends, silhouettes):
    t, o = backends
    norm, _ = silhouettes
    (zt, et), (zo, eo) = t.describe(norm), o.describe(norm)
    assert np.array_equal(et, eo) and zt.shape == zo.shape
    assert np.abs(zt - zo).sum(axis=1).max() <= 2 * 2.0 / t.tracker.config.n_points + 1e-5  # one moved point's votes


def test_decode_writes_what_save_bvh_writes(backends, silhouettes, tmp_path):
    t, o = backends
    _, x = silhouettes
    x = x.numpy()
    dt = t.decode(x, fps=25.0, name="walk")
    write_bvh(tmp_path / "t.bvh", dt.hierarchy, dt.root_positions, dt.euler_deg, dt.frame_time, name=dt.name)
    motion = t.tracker.codec.decode(torch.as_tensor(x), camera_azimuth_deg=0.0, frame_time=1 / 25.0, name="walk")
    assert (tmp_path / "t.bvh").read_bytes() == save_bvh(motion, tmp_path / "ref.bvh").read_bytes()
    do = o.decode(x, fps=25.0, name="walk")  # the export's numpy decoder: the same angles
    np.testing.assert_allclose(do.euler_deg, dt.euler_deg, atol=1e-6)
    assert np.array_equal(do.root_positions, np.zeros((len(x), 3))) and do.frame_time == dt.frame_time


def test_reproject(backends, silhouettes):
    t, o = backends
    norm, x = silhouettes
    iou = t.reproject(x.numpy(), norm)
    assert iou.shape == (len(x),) and np.nanmin(iou) > 0.9  # the truth rendered back onto itself
    assert np.isnan(o.reproject(x.numpy(), norm)).all()  # no renderer without torch
    uv = t.skeleton_uv(x.numpy(), fps=30.0)
    edges = t.skeleton_edges()
    assert uv.shape[:2] == (len(x), max(max(e) for e in edges) + 1)


def test_bad_arguments():
    with pytest.raises(TypeError, match="'tracker'"):
        TorchBackend(object())
    with pytest.raises(TypeError, match="'tracker'"):
        OnnxBackend(object())
