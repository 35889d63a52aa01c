"""torchsil: 3D human pose tracking from silhouettes (Agarwal & Triggs, ICML 2004) in PyTorch.

The top-level names are imported lazily, so that ``import torchsil.runtime`` (numpy + onnxruntime + OpenCV)
never imports torch.

Quick tour::

    import torchsil
    motion = torchsil.load_bvh("walk.bvh")                 # or torchsil.load_deepmimic("humanoid3d_walk")
    tracker = torchsil.load_model("runs/default/model.pt")  # trained by `python train.py`
    result = tracker.track(masks, init="auto")              # masks [T, H, W] -> poses [T, m]
    torchsil.save_bvh(tracker.codec.decode(result.x), "tracked.bvh")
"""
from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "Skeleton": "skeleton", "Motion": "motion", "load_bvh": "bvh", "save_bvh": "bvh", "BVHError": "bvh",
    "load_deepmimic": "deepmimic", "default_clips": "deepmimic", "humanoid_skeleton": "deepmimic",
    "load_motion": "data_sources",
    "PoseCodec": "pose", "angle_error": "pose", "per_angle_error": "pose",
    "BodyModel": "body", "body_model": "body", "body_points": "body", "Camera": "camera", "project": "camera",
    "render_silhouettes": "render", "corrupt_silhouettes": "corrupt",
    "SequenceSpec": "dataset", "SilhouetteSet": "dataset", "build_silhouette_set": "dataset",
    "outline_points": "contour", "outline_points_batch": "contour", "EmptySilhouetteError": "contour",
    "ShapeContext": "shape_context", "shape_context": "shape_context", "fit_codebook": "codebook",
    "SoftHistogram": "soft_histogram", "soft_histogram": "soft_histogram",
    "SilhouetteDescriptor": "descriptor", "fit_descriptor": "descriptor",
    "Dynamics": "dynamics", "fit_dynamics": "dynamics", "fit_bridge": "bridge", "BridgeResult": "bridge",
    "KernelRVR": "rvr", "SparseKernelRegressor": "regressor",
    "fit_regressor": "regressor_fit", "make_training_pairs": "regressor_fit",
    "Tracker": "tracker", "TrackerConfig": "tracker", "TrackResult": "tracker",
    "save_model": "model_io", "load_model": "model_io", "ModelFormatError": "model_io",
    "TrainConfig": "training", "train": "training",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'torchsil' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
