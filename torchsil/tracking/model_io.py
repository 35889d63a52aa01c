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

import math
import warnings
from dataclasses import asdict, fields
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
from torchsil.runtime.atomic import UnsettledOutput, atomic_path, settle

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
    """Load and check the raw payload of a model file (see the module docstring for its layout).

    A training run killed while it renamed its outputs in is completed first (:func:`torchsil.runtime.atomic.settle`),
    so model.pt is never read beside another run's report.
    """
    path = Path(path)
    try:
        settle(path)
    except UnsettledOutput as err:
        raise ModelFormatError(f"{path}: {err.strerror}") from None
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

    Every part is checked before it is used: the keys the layout above lists, no field the tracker config does not
    know, and every weight finite (a NaN weight would track and fail only when the poses are rendered).

    Raises:
        FileNotFoundError: no file at ``path``.
        IsADirectoryError: ``path`` is a folder.
        ModelFormatError: the file is not a torchsil model; a key is missing (named); ``tracker_config`` or the
            descriptor's config has a field this torchsil does not know (named); a tensor holds NaN or inf
            (named, e.g. ``'regressor.D'``); or its stored framing is damaged.
    """
    path = Path(path)
    payload = read_model_file(path)
    _check_layout(payload, path)
    codec = _rebuild(path, "codec", lambda: PoseCodec.from_dict(payload["codec"]))
    desc = payload["descriptor"]
    descriptor = _rebuild(path, "descriptor", lambda: SilhouetteDescriptor(desc["state"]["soft_histogram.centres"],
                                                                          **desc["config"]))
    dynamics = _rebuild(path, "dynamics", lambda: Dynamics(payload["dynamics"]["A"], payload["dynamics"]["B"]))
    regressor = _rebuild(path, "regressor", lambda: SparseKernelRegressor.from_state_dict(payload["regressor"]))
    obs = _rebuild(path, "observation_regressor",
                   lambda: SparseKernelRegressor.from_state_dict(payload["observation_regressor"]))
    hyp = payload.get("hypothesis_model")
    hyp = _rebuild(path, "hypothesis_model", lambda: HypothesisModel.from_state_dict(hyp)) if hyp is not None else None
    config = _rebuild(path, "tracker_config", lambda: TrackerConfig(**payload["tracker_config"]))
    tracker = _rebuild(path, "the model", lambda: Tracker(descriptor, dynamics, regressor, obs, codec=codec,
                                                          config=config, hypothesis_model=hyp,
                                                          framing=stored_framing(payload, path)))
    return tracker.to(device).eval()


#: the parts of a payload and the keys each must hold (the module docstring's layout)
_REQUIRED = {"codec": ("skeleton", "channels", "defaults", "heading_scale"), "tracker_config": (),
             "descriptor": ("config", "state"), "dynamics": ("A", "B"),
             "regressor": ("x_k", "z_k", "D", "C", "bias", "beta_x", "beta_z"),
             "observation_regressor": ("x_k", "z_k", "D", "C", "bias", "beta_x", "beta_z")}
_WEIGHTS = ("codec", "descriptor", "dynamics", "regressor", "observation_regressor", "hypothesis_model")


def _check_layout(payload: dict, path: Path) -> None:
    """Every required key present, no unknown tracker-config field, every tensor and number finite; else a
    ModelFormatError naming the key."""
    for part, keys in _REQUIRED.items():
        if not isinstance(payload.get(part), dict):
            raise ModelFormatError(f"{path}: the model lacks the key '{part}' (or it is not a mapping); the file is "
                                   f"damaged or was not written by torchsil.save_model")
        for key in keys:
            if key not in payload[part]:
                raise ModelFormatError(f"{path}: the model's '{part}' lacks the key '{key}'; the file is damaged or "
                                       f"was not written by torchsil.save_model")
    if "soft_histogram.centres" not in payload["descriptor"]["state"]:
        raise ModelFormatError(f"{path}: the model's 'descriptor.state' lacks the key 'soft_histogram.centres'")
    known = {f.name for f in fields(TrackerConfig)}
    unknown = sorted(set(payload["tracker_config"]) - known)
    if unknown:
        raise ModelFormatError(f"{path}: the model's 'tracker_config' has the field(s) {unknown} this torchsil "
                               f"({__version__}) does not know (known: {sorted(known)}); a model from another version?")
    for part in _WEIGHTS:
        if part in payload and payload[part] is not None:
            _check_finite(payload[part], part, path)
    _check_finite(payload["tracker_config"], "tracker_config", path)


def _check_finite(value, name: str, path: Path) -> None:
    """Every tensor (and float) under ``value`` finite; a ModelFormatError naming the first that is not."""
    if isinstance(value, torch.Tensor):
        if (value.is_floating_point() or value.is_complex()) and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise ModelFormatError(f"{path}: the tensor '{name}' holds {bad} NaN/inf value(s) of {value.numel()}; "
                                   f"the model is damaged (retrain it, or load an earlier copy)")
    elif isinstance(value, float):
        if not math.isfinite(value):
            raise ModelFormatError(f"{path}: '{name}' is {value!r}; the model is damaged")
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, f"{name}.{k}", path)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_finite(v, f"{name}[{i}]", path)


def _rebuild(path: Path, part: str, build):
    """``build()``, its KeyError / TypeError / ValueError turned into a ModelFormatError naming ``part``."""
    try:
        return build()
    except ModelFormatError:
        raise
    except KeyError as err:
        raise ModelFormatError(f"{path}: the model's '{part}' lacks the key {err}; the file is damaged or from "
                               f"another torchsil") from None
    except (TypeError, ValueError, RuntimeError) as err:
        raise ModelFormatError(f"{path}: the model's '{part}' is damaged or from another torchsil "
                               f"({type(err).__name__}: {err})") from None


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
