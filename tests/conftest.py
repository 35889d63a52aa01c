"""Shared fixtures: devices, dtypes, the real data beside the project, an artifacts folder to look at."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
ARTIFACTS = REPO / "tests" / "_artifacts"

torch.set_num_threads(max(1, min(2, torch.get_num_threads())))


def _devices() -> list[str]:
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=_devices())
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(params=[torch.float32, torch.float64], ids=["f32", "f64"])
def dtype(request) -> torch.dtype:
    return request.param


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real mocap and video in ../shared/data; skip where this checkout has none beside it."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not found at {SHARED_DATA} (only present inside the torchsil workplace)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def artifacts() -> Path:
    """A folder for pictures a person may want to look at after a test run (git-ignored)."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


# ------------------------------------------------------------------------------------ one tiny trained model
#: the tiny training run shared by tests/training, tests/cli and tests/tracking (CI trains once): two short DeepMimic
#: clips, 2 views, a small descriptor and basis, one value per grid, one closed-loop round (about 20 s on one core)
TINY_TRAIN_CONFIG = dict(
    train=("humanoid3d_walk:x2", "humanoid3d_run:x2"), val="walker/turn_right1:x2", test="walker/turn_left1:x2",
    views=2, n_points=100, codebook_k=24, max_centres=200, beta_x_scales=(0.1,), beta_z_scales=(30.0,),
    heading_weights=(10.0,), obs_beta_z_scales=(3.0,), nus=(3e4,), obs_nus=(3e3,), dampings=(0.0,),
    closed_loop_rounds=1, autoinit_stride=40,
    appearance_copies=0,  # plain renders only (tests/training/test_domain_gap.py tests the clothed default)
    view_sweep=0.0,  # fixed views: with 2 the sweep would be ±90° (test_domain_gap.py tests the swept default)
)


@dataclass(frozen=True)
class TinyTraining:
    config: "object"  # the TrainConfig it was trained with
    tracker: "object"  # the returned Tracker
    report: dict  # the returned report
    out: Path  # the folder with model.pt, report.json and the plots


@pytest.fixture(scope="session")
def training_cache(tmp_path_factory):
    """TORCHSIL_CACHE pointed at a session temp folder (silhouette sets rendered once per session)."""
    old = os.environ.get("TORCHSIL_CACHE")
    os.environ["TORCHSIL_CACHE"] = str(tmp_path_factory.mktemp("torchsil_cache"))
    yield Path(os.environ["TORCHSIL_CACHE"])
    if old is None:
        os.environ.pop("TORCHSIL_CACHE", None)
    else:
        os.environ["TORCHSIL_CACHE"] = old


def tiny_train_config(out: Path | str, **changes):
    """The shared tiny TrainConfig writing to ``out``."""
    from torchsil.training.config import TrainConfig

    return TrainConfig(**{**TINY_TRAIN_CONFIG, "out": str(out), **changes})


@pytest.fixture(scope="session")
def tiny_training(tmp_path_factory, training_cache) -> TinyTraining:
    """:func:`torchsil.training.pipeline.train` once on the tiny config (a few seconds on one core)."""
    from torchsil.training.pipeline import train

    out = tmp_path_factory.mktemp("tiny_model")
    config = tiny_train_config(out)
    tracker, report = train(config, progress=False)
    return TinyTraining(config=config, tracker=tracker, report=report, out=out)


# ------------------------------------------------------------------- fixtures shared across test packages
# (defined beside their helpers; imported here so that every package's tests see them)
from hand_tracker import export_dir, observations, onnx_tracker, scene, tracker  # noqa: E402,F401
from stick_figures import masks, stick_batch  # noqa: E402,F401
from synthetic_video import synthetic_video, tiny_export, tiny_model  # noqa: E402,F401
