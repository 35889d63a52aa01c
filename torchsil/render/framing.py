"""The training framing: where the training renders put a silhouette, measured once and stored with the model.

:func:`training_framing` renders the codec's mean pose from evenly spaced azimuths through
:func:`torchsil.render.dataset.build_silhouette_set`, the very path training uses, and measures the median framing of
those renders (:func:`torchsil.runtime.framing.measure_framing`). Training calls it once; the result travels in
``model.pt`` (``Tracker.framing``) and in the ONNX export's ``meta.json``, and ``torchsil track`` reads it from
there, so tracking never renders to find it.
"""
from __future__ import annotations

import torch

from torchsil.runtime.checks import check_param
from torchsil.runtime.framing import Framing, measure_framing

__all__ = ["mean_pose", "training_framing"]


def mean_pose(codec) -> torch.Tensor:
    """The pose vector of the codec's training-mean pose at heading 0: ``[1, 0, 0, 0, means...]``, float64
    ``[1, m]``."""
    x = torch.zeros(1, codec.dim, dtype=torch.float64)
    x[0, 0] = 1.0
    for k, (j, c) in enumerate(codec.channels):
        x[0, 4 + k] = codec.defaults[j, c]
    return x


def training_framing(codec, camera, views: int = 8) -> Framing:
    """Framing of the training renders, measured on the codec's mean pose rendered from ``views`` azimuths.

    The renders follow whatever the training renders do (today: the standing body's middle at the image centre and
    its stature at ``camera.fill`` of the image height).

    Args:
        codec: the model's :class:`torchsil.mocap.pose.PoseCodec` (skeleton + training means).
        camera: the training :class:`torchsil.render.camera.Camera` (square images).
        views: evenly spaced azimuths.

    Returns:
        the :class:`torchsil.runtime.framing.Framing` (fill, centre, and ``size`` = the camera's image side) with
        which ``Framing.normalise`` frames video silhouettes like the training silhouettes.

    Raises:
        ValueError: ``views`` below 1, or a camera whose images are not square.
    """
    from torchsil.render.dataset import SequenceSpec, build_silhouette_set

    check_param("views", views, kind=int, low=1)
    H, W = camera.image_size
    if H != W:
        raise ValueError(f"'camera' must render square images (the descriptors' input), got {W}x{H}")
    motion = codec.decode(mean_pose(codec).expand(views, -1).contiguous(), name="mean pose")
    az = torch.arange(views, dtype=torch.float64) * (360.0 / views)
    rendered = build_silhouette_set([SequenceSpec(motion, az)], codec, camera=camera, use_cache=False,
                                    progress=False)
    return measure_framing(rendered.masks.cpu().numpy())
