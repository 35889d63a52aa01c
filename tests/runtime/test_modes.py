"""Tracking modes (issue 10): offline Viterbi and online beam over the training examples, in both trackers through
the one torch-free entry point (torchsil.runtime.sequence.track_modes); "single" unchanged."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from torchsil.learning.hypothesis_model import HypothesisModel, fit_hypothesis_model
from torchsil.runtime.hypotheses import HypothesisTables
from torchsil.runtime.sequence import resolve_mode, track_modes, track_offline, track_online, track_sequence

SETTINGS = dict(activity_dim=1, activity_floor=0.5, patience=2, auto_candidates=2)


# ---------------------------------------------------------------------- a synthetic problem with a known path
def _problem(T=40, seed=0):
    """Poses x_t = (cos θ, sin θ, a_t) with θ crossing 0 (the mirror's fixed point): z = (x0, x2) cannot tell θ
    from −θ, the training set holds the true path's poses, their mirrors come from the map, and distractors."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)
    th = np.radians(-60.0 + 3.0 * t)  # crosses the side view θ = 0 at t = 20
    x = np.stack([np.cos(th), np.sin(th), 0.5 * np.sin(0.2 * t)], 1)
    distract = np.stack([np.cos(rng.uniform(-3, 3, 60)), np.sin(rng.uniform(-3, 3, 60)), rng.uniform(-1, 1, 60)], 1)
    x_train = np.concatenate([x, distract])
    z_of = (lambda x: x[:, [0, 2]] * 10.0)
    tables = HypothesisTables(z=z_of(x_train).astype(np.float32), x=x_train.astype(np.float32),
                              perm=np.arange(3), sign=np.array([1.0, -1.0, 1.0]), var_z=0.05,
                              prec_x=np.full(3, 1e4), prec_d=np.full(3, 1e3), A=np.zeros((3, 3)), B=np.zeros((3, 3)))
    z = z_of(x) + rng.normal(0, 0.01, (T, 2))
    return tables, z, x


def _const_velocity_step(x1, x2, z, empty):
    return 2 * x1 - x2, np.ones((x1.shape[0], 1))


def test_offline_recovers_the_known_path():  # the Viterbi path itself (refine=0; the refinement: test_refinement.py)
    tables, z, x = _problem()
    empty = np.zeros(len(z), bool)
    got, src = track_offline(tables, z, empty, np.zeros_like(x), x[:2], hypotheses=5, refine=0)
    np.testing.assert_allclose(got, x, atol=1e-6)  # the true branch through the crossing, not its mirror
    assert (src[:2] == -3).all() and (src[2:] >= 0).all()
    # without initial poses: the true path or its mirror (the silhouettes cannot tell them apart), never a mixture
    auto, _ = track_offline(tables, z, empty, np.zeros_like(x), None, hypotheses=5, refine=0)
    mirrored = x * tables.sign
    assert np.allclose(auto, x, atol=1e-6) or np.allclose(auto, mirrored, atol=1e-6)


def test_online_recovers_the_known_path():
    tables, z, x = _problem()
    empty = np.zeros(len(z), bool)
    got, _ = track_online(tables, _const_velocity_step, z, empty, np.zeros_like(x), x[:2], hypotheses=10,
                          nearest=5, lag=5, min_separation=0.0)
    np.testing.assert_allclose(got, x, atol=1e-6)  # the candidates beat the step's drifting constant velocity


def test_offline_coasts_on_empty_frames():
    tables, z, x = _problem()
    empty = np.zeros(len(z), bool)
    empty[[10, 11, 12]] = True
    z[empty] = 0.0
    got, src = track_offline(tables, z, empty, np.zeros_like(x), x[:2], hypotheses=5, refine=0)
    assert (src[empty] == -2).all()
    np.testing.assert_allclose(got[10], tables.predict(got[9:10], got[8:9])[0])
    np.testing.assert_allclose(got[12], tables.predict(got[11:12], got[10:11])[0])
    np.testing.assert_allclose(got[~empty], x[~empty], atol=1e-6)


def test_single_is_track_sequence_and_errors_name_the_argument():
    tables, z, x = _problem()
    empty = np.zeros(len(z), bool)
    obs_x = x + 0.01
    a = track_modes(_const_velocity_step, z, empty, obs_x, x[:2], mode="single", tables=tables, **SETTINGS)
    b = track_sequence(_const_velocity_step, z, empty, obs_x, x[:2], **SETTINGS)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.reinitialised, b.reinitialised)
    assert resolve_mode("auto", False) == "single" and resolve_mode("auto", True) == "offline"
    with pytest.raises(ValueError, match="'mode'"):
        track_modes(_const_velocity_step, z, empty, obs_x, mode="viterbi", tables=tables, **SETTINGS)
    with pytest.raises(ValueError, match="'mode'.*single"):
        track_modes(_const_velocity_step, z, empty, obs_x, mode="offline", tables=None, **SETTINGS)
    for bad in (0, -3):
        with pytest.raises(ValueError, match="'hypotheses'"):
            track_modes(_const_velocity_step, z, empty, obs_x, mode="offline", hypotheses=bad, tables=tables,
                        **SETTINGS)
    with pytest.raises(ValueError, match="'hypotheses'"):  # more than the examples
        track_modes(_const_velocity_step, z, empty, obs_x, mode="offline", hypotheses=10_000, tables=tables,
                    **SETTINGS)
    with pytest.raises(TypeError, match="'hypotheses'"):
        track_modes(_const_velocity_step, z, empty, obs_x, mode="online", hypotheses=2.5, tables=tables, **SETTINGS)
    with pytest.raises(ValueError, match="'start_frame'"):  # a single-mode setting is not silently dropped
        track_modes(_const_velocity_step, z, empty, obs_x, mode="offline", start_frame=3, tables=tables, **SETTINGS)


def test_tables_round_trip_through_arrays():
    tables, _, _ = _problem()
    back = HypothesisTables.from_arrays(tables.arrays())
    for k, v in tables.arrays().items():
        assert np.array_equal(np.asarray(v), back.arrays()[k]), k
    with pytest.raises(ValueError, match="prec_d"):
        HypothesisTables.from_arrays({k: v for k, v in tables.arrays().items() if k != "prec_d"})


# ---------------------------------------------------------------------- both trackers, one implementation
@pytest.fixture(scope="module")
def hyp_tracker(scene, tracker):
    """The runtime tests' tracker with a hypothesis model (examples: the 12 training views; validation: the
    tracked view's true poses, a test-only shortcut)."""
    import copy

    train = scene["train"]
    keep = ~train.empty
    with torch.no_grad():
        z_train = tracker.descriptor(train.points[keep], train.valid[keep])
        z_val, _ = tracker.describe(scene["masks"])
    ok = torch.ones(len(z_val), dtype=torch.bool)
    model, diag = fit_hypothesis_model(z_train, train.x[keep].float(), z_val[:20], scene["x_true"][:20],
                                       scene["codec"], tracker.dynamics, max_examples=200, seed=0)
    assert diag["examples"] == 200 and diag["examples_total"] == int(keep.sum()) and ok.all()
    trk = copy.deepcopy(tracker)
    trk.hypothesis_model = model
    return trk


@pytest.fixture(scope="module")
def hyp_export(hyp_tracker, tmp_path_factory):
    from torchsil.deploy.onnx_export import export_onnx
    from torchsil.runtime import OnnxTracker
    from torchsil.tracking.model_io import load_model, save_model

    folder = tmp_path_factory.mktemp("hyp_export")
    path = save_model(hyp_tracker, folder / "model.pt", train_config={"fps": 25.0})
    loaded = load_model(path)
    assert loaded.hypothesis_model is not None
    for k, v in hyp_tracker.hypothesis_model.state_dict().items():
        assert torch.equal(v, loaded.hypothesis_model.state_dict()[k]), k
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        paths = export_onnx(path, folder / "onnx", example_batch=2)
    assert "examples" in paths
    return OnnxTracker(folder / "onnx")


@pytest.mark.parametrize("mode", ["offline", "online"])
def test_torch_and_onnx_trackers_give_the_same_track(hyp_tracker, hyp_export, observations, scene, mode):
    z, empty = observations
    init = scene["x_true"][:2]
    for given in (init, "auto"):
        a = hyp_tracker.track_observations(z, empty, given, mode=mode, hypotheses=8)
        b = hyp_export.track_observations(z.numpy(), empty.numpy(), given if isinstance(given, str) else given.numpy(),
                                          mode=mode, hypotheses=8)
        np.testing.assert_allclose(a.x.numpy(), b.x, atol=1e-4)
        np.testing.assert_allclose(a.activity.numpy(), b.activity, rtol=1e-3, atol=1e-6)
        assert np.array_equal(a.coasted.numpy(), b.coasted) and not b.reinitialised.any()
    assert a.x.shape == (len(z), hyp_tracker.pose_dim)
    # the default mode with a hypothesis model is offline
    if mode == "offline":
        d = hyp_tracker.track_observations(z, empty, init)
        assert torch.equal(d.x, hyp_tracker.track_observations(z, empty, init, mode="offline").x)


def test_single_mode_is_unchanged_and_default_without_examples(hyp_tracker, tracker, observations, scene):
    z, empty = observations
    init = scene["x_true"][:2]
    a = tracker.track_observations(z, empty, init)  # no hypothesis model: the default is single
    b = hyp_tracker.track_observations(z, empty, init, mode="single")
    assert torch.equal(a.x, b.x) and torch.equal(a.reinitialised, b.reinitialised)
    with pytest.raises(ValueError, match="'mode'"):
        tracker.track_observations(z, empty, init, mode="offline")
    with pytest.raises(ValueError, match="'mode'"):
        hyp_tracker.track_observations(z, empty, init, mode="beam")
    with pytest.raises(ValueError, match="'hypotheses'"):
        hyp_tracker.track_observations(z, empty, init, mode="online", hypotheses=0)


def test_onnx_export_without_examples_has_single_only(onnx_tracker, observations):
    z, empty = observations
    assert onnx_tracker.hypothesis_tables is None and "examples" not in onnx_tracker.meta["files"]
    with pytest.raises(ValueError, match="'mode'"):
        onnx_tracker.track_observations(z.numpy(), empty.numpy(), mode="online")


def test_hypothesis_model_checks_its_arguments(scene, tracker):
    x = torch.zeros(5, tracker.pose_dim)
    with pytest.raises(ValueError, match="'perm'"):
        HypothesisModel(torch.zeros(5, 3), x, torch.arange(3), torch.ones(tracker.pose_dim), 1.0,
                        torch.ones(tracker.pose_dim), torch.ones(tracker.pose_dim))
    with pytest.raises(TypeError, match="'codec'"):
        fit_hypothesis_model(torch.zeros(5, 3), x, torch.zeros(4, 3), torch.zeros(4, tracker.pose_dim), None,
                             tracker.dynamics)
