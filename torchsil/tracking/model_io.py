"""model.pt: a trained tracker that rebuilds without the training data.

The file is a plain ``torch.save`` of tensors and JSON-able data (loadable with ``weights_only=True``):

    {"format": "torchsil-model", "format_version": 1, "torchsil_version": ...,
     "codec": PoseCodec.to_dict(), "tracker_config": {...}, "train_config": {...},
     "descriptor": {"config": {...}, "state": state_dict}, "dynamics": state_dict,
     "regressor": state_dict, "observation_regressor": state_dict,
     "hypothesis_model": state_dict,            # optional (issue 10): absent in older files → mode "single" only
     "framing": Framing.to_json() | None}       # 0.2: absent in older files → measured at load

``hypothesis_model`` holds :class:`torchsil.learning.hypothesis_model.HypothesisModel`'s buffers (the training
examples, float32, the mirror map and the noise scales) for the offline / online tracking modes. ``framing`` is
where the training renders put a silhouette (:func:`torchsil.render.framing.training_framing`, measured once at
training): ``torchsil track`` and the ONNX export read it from here. A file written before it was stored (torchsil
0.1) gets it measured once by :func:`load_model`, with a warning.
"""
from __future__ import annotations

from dataclasses import asdict
import warnings
from pathlib import Path

import torch

from torchsil import __version__
from torchsil.descriptors.descriptor import SilhouetteDescriptor
from torchsil.learning.dynamics import Dynamics
from torchsil.learning.hypothesis_model import HypothesisModel
from torchsil.mocap.pose import PoseCodec
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.runtime.conventions import MODEL_FORMAT, MODEL_FORMAT_VERSION
from torchsil.runtime.framing import Framing, FramingError
from torchsil.tracking.tracker import Tracker, TrackerConfig
from torchsil.runtime.atomic import atomic_path

__all__ = ["save_model", "load_model", "read_model_file", "training_camera", "ModelFormatError", "MODEL_FORMAT",
           "MODEL_FORMAT_VERSION"]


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
    payload["framing"] = None if tracker.framing is None else tracker.framing.to_json()  # None: built without one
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
        ModelFormatError: the file is not a torchsil model, or its stored framing is damaged.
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
                      hypothesis_model=hyp, framing=stored_framing(payload, path))
    return tracker.to(device).eval()


def training_camera(payload: dict):
    """The camera the model's training silhouettes were rendered with (``train_config["image_size"]``, 128 else)."""
    from torchsil.render.camera import Camera

    size = int((payload.get("train_config") or {}).get("image_size", 128))
    return Camera(image_size=(size, size))


def stored_framing(payload: dict, path: str | Path = "model.pt") -> Framing | None:
    """The payload's training framing (None for a tracker saved without one); for a file written before it was
    stored, measured now (with a warning).

    Raises:
        ModelFormatError: the stored ``"framing"`` is damaged (names the field).
    """
    if "framing" in payload:
        if payload["framing"] is None:
            return None
        try:
            return Framing.from_json(payload["framing"], f"{path}: 'framing'")
        except FramingError as err:
            raise ModelFormatError(str(err)) from None
    from torchsil.render.framing import training_framing

    warnings.warn(f"{path} stores no training framing (written before torchsil 0.2): measured it now from the "
                  f"mean pose; save the model again (torchsil.save_model) to store it", stacklevel=3)
    return training_framing(PoseCodec.from_dict(payload["codec"]), training_camera(payload))
