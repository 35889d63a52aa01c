"""How well a tracked pose explains the silhouette it was tracked from: the reprojection IoU.

The tracker never compares its pose with the image; it regresses the pose from a descriptor. A direct check of a
track is to render the recovered pose back into the image the tracker saw and measure the overlap:

    ``IoU_t = |R(x_hat_t) ∩ S_t| / |R(x_hat_t) ∪ S_t|``

with ``R`` the training renderer (the plain capsule body of :func:`torchsil.render.body.body_model` on the codec's
skeleton, seen by the training :class:`~torchsil.render.camera.Camera` at azimuth 0 aimed at
:func:`~torchsil.render.silhouettes.standing_centre`, exactly as :func:`torchsil.render.dataset.build_silhouette_set`
renders training silhouettes) and ``S_t`` the observed silhouette. A pose vector x is relative to the camera (its
heading is the body's heading seen from the camera), so x decodes at camera azimuth 0 and renders from azimuth 0.

Two framings:

* ``framing=None``: the render is compared as rendered. Right for silhouettes rendered as training does (the
  tracker's own test sequence: :func:`reference_reprojection_iou`); the true poses give IoU 1 there.
* ``framing=(fill, centre_u, centre_v)``: the render is first reframed by
  :func:`torchsil.runtime.framing.normalise_silhouettes` with that framing, as the video silhouettes were before
  tracking (``torchsil track``): a silhouette carries no global position or scale, so neither may the comparison.

A frame whose observed silhouette is empty (a coasted frame) has no IoU: NaN. The summary figures are
:func:`torchsil.runtime.quality.iou_summary`.

Example:
    >>> import torch
    >>> a = torch.zeros(2, 4, 4, dtype=torch.bool); a[:, :2] = True
    >>> b = torch.zeros(2, 4, 4, dtype=torch.bool); b[0, :1] = True
    >>> mask_iou(a, b)
    tensor([0.5000,    nan], dtype=torch.float64)
"""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape, check_tensor
from torchsil.runtime.framing import Framing

__all__ = ["mask_iou", "render_poses", "reprojection_iou", "reference_reprojection_iou"]


def mask_iou(rendered: Tensor, observed: Tensor) -> Tensor:
    """Per-frame intersection over union of two mask stacks; NaN where ``observed`` is empty.

    Args:
        rendered: bool masks (the model's render).
        observed: bool masks of the same shape (the silhouettes the tracker saw).

    Returns:
        float64 IoU in [0, 1] per frame (0 where the render is empty and the observation is not), on the inputs'
        device.

    Shape:
        ``[T, H, W]``, ``[T, H, W]`` → ``[T]``.
    """
    dims = check_shape(check_tensor(rendered, "rendered"), "rendered", ["T", "H", "W"])
    check_shape(check_tensor(observed, "observed"), "observed", [dims["T"], dims["H"], dims["W"]])
    for name, m in (("rendered", rendered), ("observed", observed)):
        if m.dtype != torch.bool:
            raise TypeError(f"'{name}' must be a bool tensor, got dtype {m.dtype} instead")
    inter = (rendered & observed).flatten(1).sum(1).double()  # [T]
    union = (rendered | observed).flatten(1).sum(1).double()  # [T]
    iou = inter / union.clamp_min(1.0)
    return torch.where(observed.flatten(1).any(1), iou, torch.full_like(iou, float("nan")))


def _codec_of(tracker_or_codec: Any):
    from torchsil.mocap.pose import PoseCodec

    codec = getattr(tracker_or_codec, "codec", tracker_or_codec)
    if not isinstance(codec, PoseCodec):
        raise TypeError(f"'tracker_or_codec' must be a Tracker with a PoseCodec or a PoseCodec, got "
                        f"{type(tracker_or_codec).__name__} instead")
    return codec


def render_poses(tracker_or_codec: Any, x: Tensor, camera=None, *, image_size: tuple[int, int] = (128, 128),
                 chunk: int = 256) -> Tensor:
    """Silhouettes of pose vectors rendered as the training renders are (plain capsule body, azimuth 0).

    Args:
        tracker_or_codec: a :class:`~torchsil.tracking.tracker.Tracker` (its ``codec``) or a
            :class:`~torchsil.mocap.pose.PoseCodec`.
        x: pose vectors (relative to the camera).
        camera: the training :class:`~torchsil.render.camera.Camera`; default ``Camera(image_size=image_size)``
            (the training default camera at that size).
        image_size: ``(H, W)`` of the default camera.
        chunk: poses rasterised at once (:func:`~torchsil.render.silhouettes.render_silhouettes`).

    Returns:
        bool masks on x's device.

    Shape:
        ``[T, m]`` → ``[T, H, W]``.
    """
    from torchsil.render.body import body_model, body_points
    from torchsil.render.camera import Camera
    from torchsil.render.silhouettes import render_silhouettes, standing_centre

    codec = _codec_of(tracker_or_codec)
    check_shape(check_tensor(x, "x"), "x", ["T", codec.dim])
    if camera is None:
        camera = Camera(image_size=tuple(int(v) for v in image_size))
    elif not isinstance(camera, Camera):
        raise TypeError(f"'camera' must be a torchsil.render.camera.Camera, got {type(camera).__name__} instead")
    if not torch.isfinite(x).all():
        raise ValueError("'x' must hold finite pose vectors, got nan/inf")
    motion = codec.decode(x.detach(), camera_azimuth_deg=0.0)
    up = motion.skeleton.up
    body = body_model(motion.skeleton)
    pts = body_points(motion).to(x.device)  # [T, P, 3]
    T = pts.shape[0]
    return render_silhouettes(pts, body, torch.zeros(T, dtype=pts.dtype, device=pts.device), camera=camera, up=up,
                              height=body.stature, target=standing_centre(pts, body, up), chunk=chunk)


def reprojection_iou(tracker_or_codec: Any, x: Tensor, silhouettes: Any, *, camera=None,
                     framing: Framing | None = None, chunk: int = 256) -> Tensor:
    """Per-frame IoU of the rendered tracked pose with the silhouette the tracker saw (module docstring).

    Args:
        tracker_or_codec: a Tracker (its ``codec``) or a PoseCodec.
        x: the tracked pose vectors, one per frame.
        silhouettes: the observed masks (bool or 0/1; tensor or numpy array), in the image the tracker saw.
        camera: the training camera; default the training default at the silhouettes' size.
        framing: a :class:`torchsil.runtime.framing.Framing` (a tracker's ``framing``): reframe the render with
            ``framing.normalise`` as the observed silhouettes were (``None``: compare the render as rendered); its
            ``size`` must be the silhouettes'. Reframing runs in numpy on the CPU.
        chunk: poses rendered at once.

    Returns:
        float64 IoU per frame on x's device; NaN where the observed silhouette is empty.

    Shape:
        x ``[T, m]``, silhouettes ``[T, H, W]`` → ``[T]``.

    Example:
        >>> from torchsil.mocap.pose import PoseCodec
        >>> from torchsil.mocap.deepmimic import load_deepmimic
        >>> motion = load_deepmimic("humanoid3d_walk")
        >>> codec = PoseCodec.from_motions([motion])
        >>> x = codec.encode(motion)[:3]
        >>> seen = render_poses(codec, x, image_size=(64, 64))       # the truth rendered as training does
        >>> reprojection_iou(codec, x, seen).tolist()
        [1.0, 1.0, 1.0]
    """
    check_tensor(x, "x")
    check_param("chunk", chunk, kind=int, low=1)
    obs = torch.as_tensor(silhouettes, device=x.device)
    dims = check_shape(obs, "silhouettes", [x.shape[0] if x.ndim else "T", "H", "W"])
    if obs.dtype != torch.bool:
        if obs.is_floating_point() or obs.is_complex():
            raise TypeError(f"'silhouettes' must be bool or integer 0/1 masks, got dtype {obs.dtype} instead")
        obs = obs != 0
    size = (dims["H"], dims["W"])
    if camera is not None and tuple(camera.image_size) != size:
        raise ValueError(f"'camera' renders {tuple(camera.image_size)} images but 'silhouettes' are {size}")
    rendered = render_poses(tracker_or_codec, x, camera, image_size=size, chunk=chunk)
    if framing is not None:
        if not isinstance(framing, Framing):
            raise TypeError(f"'framing' must be a torchsil.runtime.framing.Framing, got {type(framing).__name__}")
        if size != (framing.size, framing.size):
            raise ValueError(f"'framing' reframes into {framing.size}x{framing.size} images, but 'silhouettes' are "
                             f"{size[1]}x{size[0]}")
        r = rendered.cpu().numpy()
        found = r.reshape(r.shape[0], -1).any(axis=1)
        rendered = torch.from_numpy(framing.normalise(r, found)).to(x.device)
    return mask_iou(rendered, obs)


def reference_reprojection_iou(tracker: Any, x_hat: Tensor, silhouettes: Any, *, camera=None,
                               per_frame: bool = False) -> dict:
    """The reference figure: reprojection IoU of a track of silhouettes rendered as training renders them.

    The training pipeline tracks its test sequence (rendered by :func:`torchsil.render.dataset.build_silhouette_set`
    from one camera); rendering that track back and comparing with the test renders gives the IoU a perfect
    front end would allow, the figure to read a video's ``reprojection_iou`` against. Call it as::

        reference_reprojection_iou(tracker, autoinit.full.x, renders.test.masks, camera=renders.camera)  # default mode

    Args:
        tracker: the trained Tracker (or its PoseCodec).
        x_hat: the tracked poses of the test sequence.
        silhouettes: the test renders the track came from.
        camera: the camera they were rendered with (``renders.camera``).
        per_frame: add ``"iou"``, the per-frame values as a list (4 digits).

    Returns:
        :func:`torchsil.runtime.quality.iou_summary` of the per-frame IoU (``median``, ``p10``, ``frac_below``,
        ``threshold``, ``frames``), JSON-ready.
    """
    check_param("per_frame", per_frame, kind=bool)
    from torchsil.runtime.quality import iou_summary

    iou = reprojection_iou(tracker, x_hat, silhouettes, camera=camera).cpu().numpy()
    out = iou_summary(iou)
    if per_frame:
        out["iou"] = [round(float(v), 4) for v in iou]
    return out

