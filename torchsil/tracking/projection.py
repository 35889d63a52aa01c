"""The tracked skeleton in the video's own pixels, through the very reframing the reprojection IoU uses.

A tracked pose is rendered as training renders it (:func:`torchsil.tracking.quality.render_poses`: the training
camera at azimuth 0, aimed at the standing body's middle); the render is reframed like the observed silhouette was
(``framing.transforms`` of the rendered mask: the same similarity ``framing.normalise`` applies, so the rendered and
observed silhouettes share one normalised image, as :func:`torchsil.tracking.quality.reprojection_iou` compares
them); the frame's own normalisation is then undone (:func:`to_frame`). So a joint lands on the video where the
rendered silhouette, reframed, lands on the observed one.
:mod:`torchsil.tracking.keypoints` names the limb joints among the body points and scores them against a 2D
reference.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from torchsil._checks import check_shape, check_tensor
from torchsil.render.camera import Camera
from torchsil.runtime.framing import Framing

__all__ = ["project_skeleton", "framed_points", "to_frame"]

def project_skeleton(motion, camera: Camera) -> np.ndarray:
    """Pixel positions of every body point in the training camera at azimuth 0, framed as the training renders.

    The camera looks at :func:`torchsil.render.silhouettes.standing_centre` and scales the body's stature to
    ``camera.fill``, as :func:`torchsil.render.dataset.build_silhouette_set` renders training silhouettes.

    Shape:
        ``[T, J + E, 2]`` (u, v) continuous pixel coordinates of the normalised image.
    """
    from torchsil.render.body import body_model, body_points
    from torchsil.render.camera import project
    from torchsil.render.silhouettes import standing_centre

    up = motion.skeleton.up
    body = body_model(motion.skeleton)
    pts = body_points(motion)  # [T, P, 3]
    T = pts.shape[0]
    uv, _ = project(pts, standing_centre(pts, body, up), torch.zeros(T, dtype=pts.dtype, device=pts.device),
                    camera, up, body.stature)
    return uv.cpu().numpy()


def framed_points(tracker_or_codec: Any, x: Tensor, framing: Framing, camera: Camera | None = None) -> np.ndarray:
    """Every body point of the poses in the normalised image the tracker saw: rendered, then reframed.

    Args:
        tracker_or_codec: a Tracker (its codec) or a PoseCodec.
        x: pose vectors ``[T, m]``.
        framing: the training framing the observed silhouettes were normalised with.
        camera: the training camera (default: the training default at the framing's size).

    Returns:
        float64 ``[T, P, 2]`` (u, v) continuous pixel coordinates of the ``framing.size`` square image (pixel
        centres at ``i + 0.5``); NaN where a pose renders empty.
    """
    from torchsil.tracking.quality import _codec_of, render_poses

    check_shape(check_tensor(x, "x"), "x", ["T", "m"])
    if not isinstance(framing, Framing):
        raise TypeError(f"'framing' must be a torchsil.runtime.framing.Framing, got {type(framing).__name__}")
    camera = camera or Camera(image_size=(framing.size, framing.size))
    if tuple(camera.image_size) != (framing.size, framing.size):
        raise ValueError(f"'camera' renders {tuple(camera.image_size)} images, the framing {framing.size} squares")
    codec = _codec_of(tracker_or_codec)
    rendered = render_poses(codec, x, camera).cpu().numpy()
    found = rendered.reshape(rendered.shape[0], -1).any(axis=1)
    transforms = framing.transforms(rendered, found)  # the render's own reframing, as reprojection_iou applies it
    uv = project_skeleton(codec.decode(x.detach(), camera_azimuth_deg=0.0), camera).astype(np.float64)
    s, t = transforms[:, 0, 0][:, None, None], transforms[:, :, 2][:, None, :]
    return s * uv + t


def to_frame(points: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Normalised-image points back to the video frame: the inverse of each frame's normalisation similarity.

    Args:
        points: ``[T, P, 2]`` continuous pixel coordinates in the normalised image.
        transforms: ``[T, 2, 3]`` per-frame similarities (``Framing.transforms``; NaN where no silhouette).

    Returns:
        ``[T, P, 2]`` continuous frame pixel coordinates (pixel centres at ``i + 0.5``); NaN where the frame has no
        transform.
    """
    points, transforms = np.asarray(points, np.float64), np.asarray(transforms, np.float64)
    if points.ndim != 3 or points.shape[2] != 2 or transforms.shape != (points.shape[0], 2, 3):
        raise ValueError(f"'points' must be [T, P, 2] and 'transforms' [T, 2, 3], got {list(points.shape)} and "
                         f"{list(transforms.shape)}")
    s, t = transforms[:, 0, 0][:, None, None], transforms[:, :, 2][:, None, :]
    return (points - t) / s
