"""torchsil.runtime.OnnxTracker against the torch Tracker: descriptors, whole tracked sequences (given and automatic
initialisation, coasting, track-loss re-initialisation), the numpy pose decoder, errors, and a torch-free import."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from torchsil.runtime import OnnxTracker, OnnxTrackResult, PoseDecoder, RuntimeFormatError

REPO = Path(__file__).resolve().parents[2]
ANGLE_TOL = 1e-3  # degrees: the parity bound on decoded poses


def _angle_diff(onnx_tracker, x_onnx, tracker, x_torch) -> float:
    """Largest difference (degrees) between the decoded angles of two pose sequences, the heading's measured as
    the arc it spans on the heading circle of radius ``heading_scale``.

    x holds the heading as ``heading_scale·(cos θ, sin θ)`` so that a unit of x is a degree of turning
    (torchsil.mocap.pose). Where a regressed pair is much shorter than heading_scale (the tracker unsure of the
    heading) atan2 magnifies any difference in x by heading_scale / |pair|; scaling the heading difference by
    |pair| / heading_scale measures it in those degree units, like every other angle.
    """
    a = onnx_tracker.angles(x_onnx)
    b = tracker.codec.angles(torch.as_tensor(x_torch).double()).numpy()
    d = np.abs((a - b + 180.0) % 360.0 - 180.0)  # [T, n_angles]
    radius = np.hypot(*np.asarray(x_torch, np.float64)[:, :2].T) / tracker.codec.heading_scale  # [T]
    d[:, 0] *= np.minimum(radius, 1.0)
    return float(d.max())


def _same_flags(res: OnnxTrackResult, ref) -> bool:
    return (res.start_frame == ref.start_frame and np.array_equal(res.reinitialised, ref.reinitialised.numpy())
            and np.array_equal(res.coasted, ref.coasted.numpy()))


# ---------------------------------------------------------------------- descriptor
@pytest.mark.parametrize("n_points", [None, 77])  # the traced N (120) and another one
def test_describe_matches_torch(onnx_tracker, tracker, scene, n_points):
    masks = scene["masks"][15:24]  # batch 9, with the two blank frames
    z, empty = onnx_tracker.describe(masks, batch_size=4)  # runs of 4, 4, 1: batch sizes other than the export's
    if n_points is not None:  # a different number of points through the same graph
        from torchsil.runtime.outline import outline_points_array

        pts, val, empty = outline_points_array(masks, n_points)
        (z,) = onnx_tracker.sessions["descriptor"].run(["z"], {"points": pts, "valid": val})
        with torch.no_grad():
            ref_z = tracker.descriptor(torch.from_numpy(pts), torch.from_numpy(val)).numpy()
        ref_empty = empty
    else:
        with torch.no_grad():
            ref_z, ref_empty = (t.numpy() for t in tracker.describe(masks))
    assert z.shape == (9, tracker.descriptor.k) and z.dtype == np.float32
    assert np.array_equal(empty, ref_empty) and empty[6:8].all() and (z[empty] == 0).all()
    assert np.allclose(z[~empty].sum(1), 1.0, atol=1e-5)
    # ONNX Runtime's float32 atan2/log may move a pair within an ulp of a bin edge to the next bin
    # (tests/deploy/test_descriptor_onnx.py); one moved pair changes one point's votes, i.e. z by at most 2/N in L1
    N = n_points or tracker.config.n_points
    l1 = np.abs(z - ref_z).sum(1)
    assert (l1 <= 2 * 2.0 / N).all() and np.median(l1) < 1e-5


# ---------------------------------------------------------------------- whole sequences
def test_track_given_init_matches_torch(onnx_tracker, tracker, observations, scene):
    z, empty = observations
    init = scene["x_true"][:2]
    res = onnx_tracker.track_observations(z.numpy(), empty.numpy(), init.numpy())
    with torch.no_grad():
        ref = tracker.track_observations(z, empty, init)
    assert isinstance(res, OnnxTrackResult) and res.x.shape == tuple(ref.x.shape) and res.x.dtype == np.float32
    assert res.activity.shape == tuple(ref.activity.shape)
    assert _same_flags(res, ref) and res.coasted[[21, 22]].all()
    assert np.median(res.total_activity[~res.coasted]) > 1e-3  # kernels active along the track
    assert _angle_diff(onnx_tracker, res.x, tracker, ref.x) <= ANGLE_TOL
    assert np.abs(res.activity - ref.activity.numpy()).max() < 1e-4


def test_track_auto_init_matches_torch(onnx_tracker, tracker, observations):
    z, empty = observations
    for start in (None, 30):
        res = onnx_tracker.track_observations(z.numpy(), empty.numpy(), "auto", start_frame=start)
        with torch.no_grad():
            ref = tracker.track_observations(z, empty, "auto", start_frame=start)
        assert _same_flags(res, ref)
        assert _angle_diff(onnx_tracker, res.x, tracker, ref.x) <= ANGLE_TOL
        obs_x, _ = onnx_tracker.observe(z.numpy())
        s = res.start_frame
        assert np.array_equal(res.x[s:s + 2], obs_x[s:s + 2])  # started from the observation-only estimate
        assert start is None or s == start


def test_track_loss_reinitialises_like_torch(onnx_tracker, tracker, observations):
    """A state far from every x_k silences the kernels: re-initialisation after `patience` lost frames."""
    z, empty = observations
    init = np.full((2, tracker.pose_dim), 400.0, np.float32)
    res = onnx_tracker.track_observations(z.numpy(), empty.numpy(), init)
    with torch.no_grad():
        ref = tracker.track_observations(z, empty, torch.from_numpy(init))
    assert res.reinitialised.any() and _same_flags(res, ref)
    obs_x, _ = onnx_tracker.observe(z.numpy())
    assert np.array_equal(res.x[res.reinitialised], obs_x[res.reinitialised])
    assert _angle_diff(onnx_tracker, res.x, tracker, ref.x) <= ANGLE_TOL
    off = onnx_tracker.track_observations(z.numpy(), empty.numpy(), init, reinit=False)
    assert not off.reinitialised.any()


def test_track_from_masks_matches_torch(onnx_tracker, tracker, scene):
    """End to end (outline → descriptor → tracker). Both sides now use their own z, which may differ by the rare
    bin move of test_describe_matches_torch, so the bound is looser than with shared z."""
    res = onnx_tracker.track(scene["masks"], "auto")
    with torch.no_grad():
        ref = tracker.track(scene["masks"], "auto")
    assert _same_flags(res, ref)
    assert _angle_diff(onnx_tracker, res.x, tracker, ref.x) <= 0.05


def test_bound_loop_equals_plain_steps(onnx_tracker, observations, scene):
    """The IOBinding loop inside track() gives exactly the poses of plain step() calls (same graph, same inputs)."""
    z, empty = (t.numpy() for t in observations)
    init = scene["x_true"][:2].numpy()
    res = onnx_tracker.track_observations(z, empty, init, reinit=False)
    xs = np.zeros_like(res.x)
    xs[:2] = init
    for t in range(2, len(z)):
        xs[t] = onnx_tracker.step(xs[t - 1][None], xs[t - 2][None], z[t][None], empty[t][None])[0][0]
    assert np.array_equal(res.x, xs)


@pytest.fixture(scope="module")
def tracker_f64(tracker, tmp_path_factory):
    """The same tracker in float64, exported (step and observation graphs in float64, the descriptor in float32)."""
    import copy
    import warnings

    from torchsil.deploy.onnx_export import export_onnx

    t64 = copy.deepcopy(tracker).double()
    out = tmp_path_factory.mktemp("onnx_f64")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_onnx(t64, out, example_points=40)
    return t64, OnnxTracker(out)


def test_float64_export_tracks_exactly_like_torch(tracker_f64, observations, scene):
    """In float64 the two trackers agree to ~1e-9°: the float32 differences above are rounding, not logic."""
    t64, o64 = tracker_f64
    assert o64.dtype == np.float64 and o64.descriptor_dtype == np.float32
    z, empty = observations[0].double(), observations[1]
    for init in (scene["x_true"][:2].double(), "auto"):
        res = o64.track_observations(z.numpy(), empty.numpy(), init if isinstance(init, str) else init.numpy())
        with torch.no_grad():
            ref = t64.track_observations(z, empty, init)
        assert res.x.dtype == np.float64 and _same_flags(res, ref)
        assert _angle_diff(o64, res.x, t64, ref.x) < 1e-7
    z32, _ = o64.describe(scene["masks"][:5])  # the float32 descriptor feeds the float64 step
    assert z32.dtype == np.float32 and o64.observe(z32)[0].dtype == np.float64


# ---------------------------------------------------------------------- decoding
def test_pose_decoder_matches_codec(onnx_tracker, tracker, scene):
    x = scene["x_true"].double()
    az = np.linspace(0.0, 400.0, len(x))  # the camera orbits: heading crosses ±180°
    ref = tracker.codec.decode(x, camera_azimuth_deg=torch.from_numpy(az)).euler_deg.numpy()
    eul = onnx_tracker.decoder.euler(x.numpy(), camera_azimuth_deg=az)
    assert eul.shape == ref.shape and np.abs(eul - ref).max() < 1e-8
    assert np.abs(onnx_tracker.angles(x.numpy()) - tracker.codec.angles(x).numpy()).max() < 1e-9
    assert onnx_tracker.decoder.angle_names == tracker.codec.angle_names == onnx_tracker.angle_names


# ---------------------------------------------------------------------- errors
def test_exceptions(onnx_tracker, observations, tmp_path, export_dir):
    m, d = onnx_tracker.pose_dim, onnx_tracker.obs_dim
    z = observations[0].numpy()
    with pytest.raises(ValueError, match="'x_prev2' must have shape"):
        onnx_tracker.step(np.zeros((2, m)), np.zeros((3, m)), np.zeros((2, d)))
    with pytest.raises(ValueError, match="'z' must have shape"):
        onnx_tracker.observe(np.zeros((2, d + 1)))
    with pytest.raises(ValueError, match="'init' parameter must be one of"):
        onnx_tracker.track_observations(z, init="first")
    with pytest.raises(ValueError, match="'init' must have shape"):
        onnx_tracker.track_observations(z, init=np.zeros((3, m)))
    with pytest.raises(ValueError, match="at least 2 frames"):
        onnx_tracker.track_observations(z[:1], init="auto")
    with pytest.raises(ValueError, match="'start_frame'"):
        onnx_tracker.track_observations(z, init="auto", start_frame=len(z) - 1)
    with pytest.raises(ValueError, match="no two consecutive non-empty"):
        onnx_tracker.track_observations(z[:4], np.array([True, False, True, False]), init="auto")
    with pytest.raises(ValueError, match="'masks' must have shape"):
        onnx_tracker.track(np.zeros((64, 64), np.uint8))
    with pytest.raises(TypeError, match="'x_prev' must be a numpy array"):
        onnx_tracker.step("pose", np.zeros((1, m)), np.zeros((1, d)))
    with pytest.raises(FileNotFoundError, match="missing meta.json"):
        OnnxTracker(tmp_path / "nowhere")
    (tmp_path / "meta.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(RuntimeFormatError, match="not a torchsil ONNX export"):
        OnnxTracker(tmp_path)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "meta.json").write_text((export_dir / "meta.json").read_text())
    with pytest.raises(FileNotFoundError, match="lacks tracker_step.onnx"):
        OnnxTracker(broken)
    with pytest.raises(ValueError, match="'threads' parameter"):
        OnnxTracker(export_dir, threads=0)


# ---------------------------------------------------------------------- torch-free
def test_runtime_never_imports_torch(export_dir, scene, tmp_path):
    """Import torchsil.runtime and track masks in a fresh interpreter: torch must never be loaded."""
    np.save(tmp_path / "masks.npy", scene["masks"][:12])
    code = textwrap.dedent(f"""
        import sys
        import numpy as np
        import torchsil.runtime as rt
        assert "torch" not in sys.modules, "importing torchsil.runtime imported torch"
        trk = rt.OnnxTracker({str(export_dir)!r})
        res = trk.track(np.load({str(tmp_path / "masks.npy")!r}), "auto")
        eul = trk.decoder.euler(res.x)
        assert res.x.shape == (12, trk.pose_dim) and eul.shape[0] == 12
        leaked = sorted(m for m in sys.modules if m == "torch" or m.startswith("torch."))
        assert not leaked, leaked
        print("ok")
    """)
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_decoder_rejects_bad_codec():
    with pytest.raises(RuntimeFormatError, match="'codec' lacks"):
        PoseDecoder({"skeleton": {}})
