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

__version__ = "0.2.0"

_EXPORTS = {  # exactly the names the README's API tour uses; everything else lives in its subpackage
    "load_bvh": "mocap.bvh", "save_bvh": "mocap.bvh", "load_deepmimic": "mocap.deepmimic", "PoseCodec": "mocap.pose",
    "body_model": "render.body", "body_points": "render.body", "render_silhouettes": "render.silhouettes",
    "corrupt_silhouettes": "render.corrupt", "outline_points_batch": "descriptors.contour",
    "fit_descriptor": "descriptors.descriptor", "fit_dynamics": "learning.dynamics", "fit_bridge": "learning.bridge",
    "KernelRVR": "learning.rvr", "fit_peers": "learning.peers", "load_model": "tracking.model_io",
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
