"""Pinhole camera at an azimuth / elevation / distance around a target point (the stand-in for POSER's camera).

Azimuth convention (fixed: :mod:`torchsil.mocap.pose` relies on it). With the horizontal axes ``(a, b)`` chosen so
that ``(a, b, up)`` is right-handed and cyclic (``up="y"``: ``a = z, b = x``; ``up="z"``: ``a = x, b = y``),
the camera centre is

    c = target + d · (cos(el)·(cos(az)·a + sin(az)·b) + sin(el)·up),      d = distance · height,

it looks at ``target`` and the image 'up' is the world up projected into the image. Rotating the body by +α
about ``up`` (right-hand rule) is therefore the same as moving the camera from ``az`` to ``az − α``.

The focal length (pixels) is chosen so that a body of height ``height`` standing at the target's depth spans
``fill`` of the image height: ``f = fill · H · distance``. The principal point is the image centre, pixel
``(u, v)`` = (column, row) with row 0 at the top and pixel centres at ``(i + 0.5, j + 0.5)``.

Implements no paper equation: it replaces the paper's POSER renders (Agarwal & Triggs 2004, §5).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape
from torchsil.runtime.conventions import HORIZONTAL_FRAME

__all__ = ["Camera", "camera_frame", "focal_length_px", "project", "horizontal_axes", "swept_azimuths"]

_AXES = HORIZONTAL_FRAME  # up -> (a, b, up) indices, right-handed and cyclic (torchsil.runtime.conventions)


@dataclass(frozen=True)
class Camera:
    """Intrinsics and placement of the silhouette camera (the per-view azimuth is passed separately).

    Args:
        image_size: ``(H, W)`` of the rendered masks in pixels.
        distance: camera-to-target distance in body heights (4 ≈ a person seen from 7 m: mild perspective).
        elevation_deg: camera elevation above the target's horizontal plane, in (-90, 90) degrees.
        fill: body height as a fraction of the image height, for a body at the target's depth.

    Example:
        >>> Camera(image_size=(64, 48)).image_size
        (64, 48)
    """

    image_size: tuple[int, int] = (128, 128)  # (H, W) pixels
    distance: float = 4.0  # in body heights: a realistic perspective, not orthographic
    elevation_deg: float = 0.0  # degrees above the horizontal
    fill: float = 0.8  # body height / image height at the target's depth

    def __post_init__(self) -> None:
        size = self.image_size
        if not (isinstance(size, (tuple, list)) and len(size) == 2):
            raise ValueError(f"The 'image_size' parameter must be a pair (H, W) of ints, got {size!r} instead")
        h = check_param("image_size[0]", size[0], kind=int, low=1)
        w = check_param("image_size[1]", size[1], kind=int, low=1)
        object.__setattr__(self, "image_size", (int(h), int(w)))
        check_param("distance", self.distance, kind=(int, float), low=0.0, low_open=True)
        check_param("elevation_deg", self.elevation_deg, kind=(int, float), low=-90.0, high=90.0,
                    low_open=True, high_open=True)
        check_param("fill", self.fill, kind=(int, float), low=0.0, low_open=True)


def horizontal_axes(up: str) -> tuple[int, int, int]:
    """The coordinate indices ``(a, b, up)`` of the azimuth convention for a ``"y"``- or ``"z"``-up world."""
    check_param("up", up, choices=tuple(_AXES))
    return _AXES[up]


def focal_length_px(camera: Camera) -> float:
    """Focal length in pixels: ``fill · H · distance`` (a body of height h at depth distance·h spans fill·H)."""
    if not isinstance(camera, Camera):
        raise TypeError(f"'camera' must be a torchsil.render.camera.Camera, got {type(camera).__name__} instead")
    return float(camera.fill * camera.image_size[0] * camera.distance)


def camera_frame(target: Tensor, azimuth_deg: Tensor, camera: Camera, up: str, height: float
                 ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Camera centre and orthonormal frame (right, image-up, forward) per view.

    Args:
        target: the point each camera looks at (world units).
        azimuth_deg: camera azimuth per view, degrees (convention in the module docstring).
        camera: intrinsics, distance (in heights) and elevation.
        up: world vertical axis, ``"y"`` or ``"z"``.
        height: body height in world units (sets the distance ``camera.distance · height``).

    Returns:
        ``(centre, right, cam_up, forward)``, each in ``target``'s dtype and device; ``forward`` points from
        the camera to the target, ``right = forward × up`` normalised, ``cam_up = right × forward``.

    Shape:
        target ``[B, 3]``, azimuth_deg ``[B]`` → four ``[B, 3]``.
    """
    dims = check_shape(target, "target", ["B", 3])
    check_shape(azimuth_deg, "azimuth_deg", [dims["B"]])
    if not isinstance(camera, Camera):
        raise TypeError(f"'camera' must be a torchsil.render.camera.Camera, got {type(camera).__name__} instead")
    ia, ib, iu = horizontal_axes(up)
    check_param("height", height, kind=(int, float), low=0.0, low_open=True)
    if not torch.is_floating_point(target):
        raise TypeError(f"'target' must be a floating-point tensor, got dtype {target.dtype} instead")
    az = torch.deg2rad(azimuth_deg.to(device=target.device, dtype=target.dtype))  # [B]
    el = math.radians(camera.elevation_deg)
    B = target.shape[0]
    direction = target.new_zeros(B, 3)  # from target to camera
    direction[:, ia] = math.cos(el) * torch.cos(az)
    direction[:, ib] = math.cos(el) * torch.sin(az)
    direction[:, iu] = math.sin(el)
    centre = target + (camera.distance * float(height)) * direction  # [B, 3]
    forward = -direction
    world_up = target.new_zeros(3)
    world_up[iu] = 1.0
    right = torch.linalg.cross(forward, world_up.expand_as(forward), dim=-1)
    right = right / right.norm(dim=-1, keepdim=True)  # |el| < 90 keeps this non-zero
    cam_up = torch.linalg.cross(right, forward, dim=-1)
    return centre, right, cam_up, forward


def project(points: Tensor, target: Tensor, azimuth_deg: Tensor, camera: Camera, up: str, height: float
            ) -> tuple[Tensor, Tensor]:
    """Perspective projection of 3D points into each view's image (pinhole, principal point at the centre).

    ``u = W/2 + f·x_c/z_c``, ``v = H/2 − f·y_c/z_c`` with camera coordinates ``x_c`` (right), ``y_c``
    (image up), ``z_c`` (depth along the viewing direction) and ``f = fill·H·distance`` pixels.

    Args:
        points: world points per view.
        target: the point each camera looks at (usually the root).
        azimuth_deg: camera azimuth per view, degrees.
        camera: the camera model.
        up: world vertical axis, ``"y"`` or ``"z"``.
        height: body height in world units.

    Returns:
        ``(uv, depth)``: pixel coordinates (u = column, v = row, row 0 at the top) and depth along the
        viewing direction (world units; positive in front of the camera).

    Shape:
        points ``[B, P, 3]``, target ``[B, 3]``, azimuth_deg ``[B]`` → uv ``[B, P, 2]``, depth ``[B, P]``.

    Example:
        >>> pts = torch.tensor([[[0.0, 0.5, 0.0]]], dtype=torch.float64)
        >>> uv, depth = project(pts, torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1), Camera(), "y", 1.0)
        >>> [round(x, 3) for x in uv[0, 0].tolist()], round(depth.item(), 3)
        ([64.0, 12.8], 4.0)
    """
    dims = check_shape(points, "points", ["B", "P", 3])
    check_shape(target, "target", [dims["B"], 3])
    if not torch.is_floating_point(points):
        raise TypeError(f"'points' must be a floating-point tensor, got dtype {points.dtype} instead")
    target = target.to(device=points.device, dtype=points.dtype)
    centre, right, cam_up, forward = camera_frame(target, azimuth_deg, camera, up, height)
    rel = points - centre[:, None, :]  # [B, P, 3]
    x_c = (rel * right[:, None, :]).sum(-1)  # [B, P]
    y_c = (rel * cam_up[:, None, :]).sum(-1)
    depth = (rel * forward[:, None, :]).sum(-1)
    f = focal_length_px(camera)
    H, W = camera.image_size
    uv = torch.stack((W / 2 + f * x_c / depth, H / 2 - f * y_c / depth), dim=-1)  # [B, P, 2]
    return uv, depth


def swept_azimuths(base_deg: float, n_frames: int, fps: float, amplitude_deg: float, period_s: float,
                   phase_rad: float = 0.0) -> Tensor:
    """A camera azimuth that sweeps smoothly about ``base_deg``: frame t at

        az(t) = base_deg + amplitude_deg · sin(2π t / (fps · period_s) + phase_rad)        (degrees).

    A fixed grid of training views only shows the body at the grid's headings (plus what the motions turn);
    sweeping each sequence's camera by up to half the grid spacing covers the headings between the views without
    more renders, and, being smooth, keeps the sequence a plausible motion (a slow turn of at most
    2π · amplitude / period degrees per second) for the dynamics.

    Returns:
        Tensor[n_frames] float64 (degrees).

    Example:
        >>> swept_azimuths(90.0, 4, 1.0, 10.0, 4.0).tolist()
        [90.0, 100.0, 90.0, 80.0]
    """
    check_param("n_frames", n_frames, kind=int, low=1)
    check_param("fps", fps, kind=(int, float), low=0.0, low_open=True)
    check_param("amplitude_deg", amplitude_deg, kind=(int, float), low=0.0)
    check_param("period_s", period_s, kind=(int, float), low=0.0, low_open=True)
    t = torch.arange(n_frames, dtype=torch.float64) / float(fps)
    phase = 2.0 * math.pi * t / float(period_s) + float(phase_rad)
    # round the sine so that the multiples of π/2 give exact values (the cache hash sees the bytes)
    return float(base_deg) + float(amplitude_deg) * torch.round(torch.sin(phase) * 1e12) / 1e12
