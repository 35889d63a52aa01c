"""Tracker: explicit state, coasting on empty frames, track-loss re-initialisation, automatic initialisation,
and model.pt round trips. Components are built by hand so each behaviour is forced, not hoped for."""
import cv2
import numpy as np
import pytest
import torch

from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.descriptors.descriptor import SilhouetteDescriptor
from torchsil.learning.dynamics import Dynamics
from torchsil.tracking.model_io import ModelFormatError, load_model, save_model
from torchsil.mocap.pose import PoseCodec
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.tracking.tracker import Tracker, TrackerConfig

M, D_OBS, P = 29, 10, 6


def _components(seed=0, beta_x=1e-4):
    g = torch.Generator().manual_seed(seed)
    desc = SilhouetteDescriptor(torch.rand(D_OBS, 60, generator=g), sigma=0.3, n_neighbours=3, n_points=64)
    dyn = Dynamics(torch.zeros(M, M), torch.zeros(M, M))  # constant velocity: x_hat = 2 x1 - x2
    x_k = torch.randn(P, M, generator=g) * 10
    z_k = torch.rand(P, D_OBS, generator=g)
    reg = SparseKernelRegressor(x_k, z_k, torch.randn(M, P, generator=g), 0.9 * torch.eye(M), torch.zeros(M),
                                beta_x, 1.0)
    obs = SparseKernelRegressor(x_k, z_k, torch.randn(M, P, generator=g) * 5, torch.zeros(M, M), torch.ones(M),
                                0.0, 1.0, observation_only=True)
    return desc, dyn, reg, obs


def _tracker(**cfg):
    desc, dyn, reg, obs = _components()
    codec = PoseCodec.from_motions([load_deepmimic("humanoid3d_walk")])
    assert codec.dim == M
    return Tracker(desc, dyn, reg, obs, codec=codec, config=TrackerConfig(n_points=64, **cfg))


def test_step_is_dynamics_then_correction_and_stateless():
    tr = _tracker()
    g = torch.Generator().manual_seed(3)
    x1, x2, z = torch.randn(4, M, generator=g), torch.randn(4, M, generator=g), torch.rand(4, D_OBS, generator=g)
    x, act = tr.step(x1, x2, z)
    x_hat = 2 * x1 - x2
    ref, ref_act = tr.regressor(x_hat, z)
    assert torch.allclose(x, ref) and torch.allclose(act, ref_act)
    again, _ = tr.step(x1, x2, z)
    assert torch.equal(x, again)  # no hidden per-frame state
    assert act.shape == (4, P)


def test_empty_frames_coast_on_the_dynamics():
    tr = _tracker()
    x1, x2, z = torch.randn(3, M), torch.randn(3, M), torch.rand(3, D_OBS)
    x, act = tr.step(x1, x2, z, empty=torch.tensor([False, True, False]))
    assert torch.allclose(x[1], 2 * x1[1] - x2[1]) and bool((act[1] == 0).all())
    full, _ = tr.step(x1, x2, z)
    assert torch.allclose(x[[0, 2]], full[[0, 2]])
    res = tr.track_observations(torch.rand(12, D_OBS), torch.tensor([False] * 5 + [True] * 3 + [False] * 4),
                                init=torch.zeros(2, M), reinit=False)
    assert res.coasted[5:8].all() and not res.coasted[:5].any()
    assert torch.allclose(res.x[5], 2 * res.x[4] - res.x[3])


def test_track_loss_reinitialises_from_the_observation_estimate():
    # a state far from every x_k: K_x ~ 0, all kernels silent -> reset after `patience` frames
    tr = _tracker(patience=3, activity_floor=1e-3)
    tr.regressor.beta_x.fill_(1.0)
    z = tr.regressor.z_k[torch.arange(20) % P]
    init = torch.full((2, M), 500.0)
    res = tr.track_observations(z, init=init, reinit=True)
    obs_x, _ = tr.observe(z)
    first = int(res.reinitialised.nonzero()[0])
    assert first == 2 + 3 - 1  # frames 2, 3, 4 lost -> reset at frame 4
    assert torch.allclose(res.x[first], obs_x[first])
    no = tr.track_observations(z, init=init, reinit=False)
    assert not no.reinitialised.any()


def test_auto_init_starts_from_the_observation_estimate():
    tr = _tracker()
    z = torch.rand(30, D_OBS)
    res = tr.track_observations(z, init="auto", start_frame=10)
    obs_x, _ = tr.observe(z)
    assert res.start_frame == 10 and torch.allclose(res.x[10], obs_x[10]) and torch.allclose(res.x[11], obs_x[11])
    assert res.x.shape == (30, M) and torch.isfinite(res.x).all()
    auto = tr.track_observations(z, init="auto")
    assert 0 <= auto.start_frame < 29


def test_track_from_masks_and_exceptions():
    tr = _tracker()
    masks = np.zeros((6, 64, 64), np.uint8)
    for t in range(6):
        cv2.ellipse(masks[t], (32, 32), (8 + t, 24), 0, 0, 360, 1, -1)
    masks[3] = 0  # empty frame
    res = tr.track(masks, init=torch.zeros(2, M))
    assert res.x.shape == (6, M) and bool(res.coasted[3]) and int(res.coasted.sum()) == 1
    with pytest.raises(ValueError, match="'init'"):
        tr.track(masks, init="first")
    with pytest.raises(ValueError, match="'init'"):
        tr.track(masks, init=torch.zeros(3, M))
    with pytest.raises(ValueError, match="'x_prev2'"):
        tr.step(torch.zeros(2, M), torch.zeros(3, M), torch.zeros(2, D_OBS))


def test_model_file_round_trip(tmp_path):
    tr = _tracker(activity_floor=0.25)
    path = save_model(tr, tmp_path / "model.pt", train_config={"fps": 30.0})
    back = load_model(path)
    z = torch.rand(9, D_OBS)
    a = tr.track_observations(z, init=torch.zeros(2, M), reinit=True)
    b = back.track_observations(z, init=torch.zeros(2, M), reinit=True)
    assert torch.equal(a.x, b.x) and back.config.activity_floor == 0.25
    assert back.codec.angle_names == tr.codec.angle_names
    assert back.descriptor.config == tr.descriptor.config


def test_model_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model at all")
    with pytest.raises(ModelFormatError, match="not a torchsil model"):
        load_model(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ModelFormatError, match="not a torchsil model"):
        load_model(other)
