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
    "Skeleton": "mocap.skeleton", "Motion": "mocap.motion", "load_bvh": "mocap.bvh", "save_bvh": "mocap.bvh", "BVHError": "mocap.bvh",
    "load_deepmimic": "mocap.deepmimic", "default_clips": "mocap.deepmimic", "humanoid_skeleton": "mocap.deepmimic",
    "load_motion": "mocap.sources",
    "PoseCodec": "mocap.pose", "angle_error": "mocap.pose", "per_angle_error": "mocap.pose",
    "BodyModel": "render.body", "body_model": "render.body", "body_points": "render.body", "Camera": "render.camera", "project": "render.camera",
    "render_silhouettes": "render.silhouettes", "corrupt_silhouettes": "render.corrupt",
    "SequenceSpec": "render.dataset", "SilhouetteSet": "render.dataset", "build_silhouette_set": "render.dataset",
    "outline_points": "descriptors.contour", "outline_points_batch": "descriptors.contour", "EmptySilhouetteError": "descriptors.contour",
    "ShapeContext": "descriptors.shape_context", "shape_context": "descriptors.shape_context", "fit_codebook": "descriptors.codebook",
    "SoftHistogram": "descriptors.soft_histogram", "soft_histogram": "descriptors.soft_histogram",
    "SilhouetteDescriptor": "descriptors.descriptor", "fit_descriptor": "descriptors.descriptor",
    "Dynamics": "learning.dynamics", "fit_dynamics": "learning.dynamics", "fit_bridge": "learning.bridge", "BridgeResult": "learning.bridge",
    "KernelRVR": "learning.rvr", "SparseKernelRegressor": "learning.regressor",
    "fit_regressor": "learning.regressor_fit", "make_training_pairs": "learning.regressor_fit",
    "Tracker": "tracking.tracker", "TrackerConfig": "tracking.tracker", "TrackResult": "tracking.tracker",
    "save_model": "tracking.model_io", "load_model": "tracking.model_io", "ModelFormatError": "tracking.model_io",
    "TrainConfig": "training.pipeline", "train": "training.pipeline",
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
