"""Fixtures for the ONNX export, deploy and runtime tests (registered by ``tests/conftest.py``): a small tracker
built by hand from rendered silhouettes of a DeepMimic walk (so its kernels are active on real outlines), exported
once per session."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from torchsil.render.camera import Camera
from torchsil.render.dataset import SequenceSpec, build_silhouette_set
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.descriptors.descriptor import SilhouetteDescriptor
from torchsil.learning.dynamics import Dynamics
from torchsil.mocap.pose import PoseCodec
from torchsil.learning.regressor import SparseKernelRegressor, kernel_activity
from torchsil.learning.regressor_fit import kernel_widths_from_data
from torchsil.descriptors.shape_context import shape_context
from torchsil.tracking.tracker import Tracker, TrackerConfig

N_POINTS = 120  # outline points (small: the descriptor graph is B·N² pairs)
IMAGE = 96
TEST_AZIMUTH = 40.0  # the tracked sequence's camera: not one of the training views
EMPTY_FRAMES = (21, 22)  # blanked in the tracked sequence: the tracker coasts there


def _ridge(F: torch.Tensor, Y: torch.Tensor, lam: float) -> torch.Tensor:
    """argmin_W ||F W - Y||² + lam ||W||² in float64."""
    F, Y = F.double(), Y.double()
    return torch.linalg.solve(F.T @ F + lam * torch.eye(F.shape[1], dtype=F.dtype), F.T @ Y)


def build_tracker(train, codec, *, config: TrackerConfig, seed: int = 0) -> Tracker:
    """A tracker fitted in closed form on ``train`` (a SilhouetteSet): codebook centres drawn from its shape
    contexts, damped constant-velocity dynamics, ridge-fitted joint (C = 0.5 I) and observation-only regressors."""
    g = torch.Generator().manual_seed(seed)
    keep = ~train.empty
    pts, val, x = train.points[keep], train.valid[keep], train.x[keep].float()
    sc = shape_context(pts, val)[val]  # [n, 60]
    centres = sc[torch.randperm(sc.shape[0], generator=g)[:32]]
    desc = SilhouetteDescriptor(centres, sigma=0.15, n_neighbours=4, n_points=N_POINTS)
    z = desc(pts, val)  # [n, 32]
    m = x.shape[1]
    dyn = Dynamics(-0.05 * torch.eye(m), torch.zeros(m, m))  # damped constant velocity, spectral radius 0.975
    beta_x, beta_z = kernel_widths_from_data(x, z)
    beta_x *= 0.01  # wide enough to span the jitter below: the kernels stay active while tracking
    idx = torch.arange(0, x.shape[0], 3)
    x_k, z_k = x[idx], z[idx]
    x_hat = x + 2.0 * torch.randn(x.shape, generator=g)  # jittered predictions, paired with the true z
    phi = kernel_activity(x_hat, z, x_k, z_k, torch.tensor(beta_x), torch.tensor(beta_z))
    ones = torch.ones(x.shape[0], 1)
    W = _ridge(torch.cat([phi, ones], 1), x - 0.5 * x_hat, 1e-3)
    reg = SparseKernelRegressor(x_k, z_k, W[:-1].T.float(), 0.5 * torch.eye(m), W[-1].float(), beta_x, beta_z)
    phi_obs = kernel_activity(x, z, x_k, z_k, torch.tensor(0.0), torch.tensor(beta_z), observation_only=True)
    p, d = x_k.shape[0], z.shape[1]
    W_obs = _ridge(torch.cat([phi_obs, z, ones], 1), x, 1e-3)  # with the linear observation term, as trained
    obs = SparseKernelRegressor(x_k, z_k, W_obs[:p].T.float(), torch.zeros(m, m), W_obs[-1].float(), 0.0, beta_z,
                                observation_only=True, L=W_obs[p:p + d].T.float())
    return Tracker(desc, dyn, reg, obs, codec=codec, config=config).eval()


@pytest.fixture(scope="session")
def scene():
    """Training renders (12 views) and a tracked sequence (another view, two blank frames) of a DeepMimic walk."""
    motion = load_deepmimic("humanoid3d_walk").repeat(2)  # two gait cycles
    codec = PoseCodec.from_motions([motion])
    camera = Camera(image_size=(IMAGE, IMAGE))
    train = build_silhouette_set([SequenceSpec(motion, float(az)) for az in np.arange(0.0, 360.0, 30.0)], codec,
                                 camera=camera, n_points=N_POINTS, use_cache=False, progress=False)
    test = build_silhouette_set([SequenceSpec(motion, TEST_AZIMUTH)], codec, camera=camera, n_points=N_POINTS,
                                use_cache=False, progress=False)
    masks = test.masks.numpy().copy()
    masks[list(EMPTY_FRAMES)] = False
    return {"motion": motion, "codec": codec, "train": train, "masks": masks, "x_true": test.x.float()}


@pytest.fixture(scope="session")
def tracker(scene):
    return build_tracker(scene["train"], scene["codec"],
                         config=TrackerConfig(activity_floor=1e-4, patience=2, auto_candidates=4, n_points=N_POINTS))


@pytest.fixture(scope="session")
def export_dir(tracker, tmp_path_factory):
    """The tracker saved as model.pt (fps 25 in its train_config) and exported from that file, as the CLI does."""
    from torchsil.deploy.onnx_export import export_onnx
    from torchsil.tracking.model_io import save_model

    folder = tmp_path_factory.mktemp("onnx_export")
    model = save_model(tracker, folder / "model.pt", train_config={"fps": 25.0})
    out = folder / "onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_onnx(model, out, example_batch=2, example_points=N_POINTS)
    return out


@pytest.fixture(scope="session")
def onnx_tracker(export_dir):
    from torchsil.runtime import OnnxTracker

    return OnnxTracker(export_dir)


@pytest.fixture(scope="session")
def observations(tracker, scene):
    """z [T, d] and empty [T] of the tracked sequence, from the torch descriptor (shared by both trackers)."""
    with torch.no_grad():
        z, empty = tracker.describe(scene["masks"])
    return z, empty
