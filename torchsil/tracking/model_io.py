"""model.pt: a trained tracker that rebuilds without the training data.

The file is a plain ``torch.save`` of tensors and JSON-able data (loadable with ``weights_only=True``):

    {"format": "torchsil-model", "format_version": 1, "torchsil_version": ...,
     "codec": PoseCodec.to_dict(), "tracker_config": {...}, "train_config": {...},
     "descriptor": {"config": {...}, "state": state_dict}, "dynamics": state_dict,
     "regressor": state_dict, "observation_regressor": state_dict,
     "hypothesis_model": state_dict}            # optional (issue 10): absent in older files → mode "single" only

``hypothesis_model`` holds :class:`torchsil.learning.hypothesis_model.HypothesisModel`'s buffers (the training
examples, float32, the mirror map and the noise scales) for the offline / online tracking modes.
"""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from torchsil import __version__
from torchsil.descriptors.descriptor import SilhouetteDescriptor
from torchsil.learning.dynamics import Dynamics
from torchsil.learning.hypothesis_model import HypothesisModel
from torchsil.mocap.pose import PoseCodec
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.runtime.conventions import MODEL_FORMAT, MODEL_FORMAT_VERSION
from torchsil.tracking.tracker import Tracker, TrackerConfig
from torchsil.runtime.atomic import atomic_path

__all__ = ["save_model", "load_model", "ModelFormatError", "MODEL_FORMAT", "MODEL_FORMAT_VERSION"]


class ModelFormatError(ValueError):
    """The file is not a torchsil model (or one of an unsupported format version)."""


def _cpu_state(module: torch.nn.Module) -> dict:
    return {k: (v.detach().cpu() if isinstance(v, torch.Tensor) else v) for k, v in module.state_dict().items()}


def save_model(tracker: Tracker, path: str | Path, *, train_config: dict | None = None) -> Path:
    """Write a tracker to ``path`` atomically (a failed write never leaves a half-written model)."""
    if not isinstance(tracker, Tracker):
        raise TypeError(f"'tracker' must be a torchsil Tracker, got {type(tracker).__name__} instead")
    if tracker.codec is None:
        raise ValueError("'tracker' has no PoseCodec: a saved model must be able to decode its poses")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "torchsil_version": __version__,
        "codec": tracker.codec.to_dict(),
        "tracker_config": asdict(tracker.config),
        "train_config": train_config or {},
        "descriptor": {"config": dict(tracker.descriptor.config), "state": _cpu_state(tracker.descriptor)},
        "dynamics": _cpu_state(tracker.dynamics),
        "regressor": _cpu_state(tracker.regressor),
        "observation_regressor": _cpu_state(tracker.observation_regressor),
    }
    if tracker.hypothesis_model is not None:
        payload["hypothesis_model"] = _cpu_state(tracker.hypothesis_model)
    with atomic_path(path) as tmp:  # a failed or interrupted write never leaves a half-written model
        torch.save(payload, tmp)
    return path


def read_model_file(path: str | Path) -> dict:
    """Load and check the raw payload of a model file (see the module docstring for its layout)."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory, not a model file")
    if not path.is_file():
        raise FileNotFoundError(f"no model file at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # pickle / zip errors of every kind: not a model file
        raise ModelFormatError(f"{path} is not a torchsil model file (torch.load could not read it: "
                               f"{e.__class__.__name__})") from e
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise ModelFormatError(f"{path} is not a torchsil model file (expected format '{MODEL_FORMAT}')")
    if payload.get("format_version") != MODEL_FORMAT_VERSION:
        raise ModelFormatError(f"{path} has model format version {payload.get('format_version')}, "
                               f"this torchsil reads version {MODEL_FORMAT_VERSION}")
    return payload


def load_model(path: str | Path, *, device: str | torch.device = "cpu") -> Tracker:
    """Rebuild a :class:`Tracker` from ``model.pt`` (no training data needed).

    Raises:
        FileNotFoundError: no file at ``path``.
        ModelFormatError: the file is not a torchsil model.
    """
    payload = read_model_file(path)
    codec = PoseCodec.from_dict(payload["codec"])
    desc = payload["descriptor"]
    descriptor = SilhouetteDescriptor(desc["state"]["soft_histogram.centres"], **desc["config"])
    dynamics = Dynamics(payload["dynamics"]["A"], payload["dynamics"]["B"])
    regressor = SparseKernelRegressor.from_state_dict(payload["regressor"])
    obs = SparseKernelRegressor.from_state_dict(payload["observation_regressor"])
    hyp = payload.get("hypothesis_model")
    hyp = HypothesisModel.from_state_dict(hyp) if hyp is not None else None
    tracker = Tracker(descriptor, dynamics, regressor, obs, codec=codec, config=TrackerConfig(**payload["tracker_config"]),
                      hypothesis_model=hyp)
    return tracker.to(device).eval()
