"""Framing silhouettes as the training renders are framed: the one :class:`Framing` type and its maths.

A :class:`Framing` says where a silhouette sits in the square image the descriptors see (its height and centre as
fractions of the side, and the side in pixels). It is measured once, at training, on renders of the model's mean
pose (:func:`measure_framing`, called by :func:`torchsil.render.framing.training_framing`), stored in ``model.pt``
and the ONNX export's ``meta.json`` (:meth:`Framing.to_json` / :meth:`Framing.from_json`), and applied to video
silhouettes by :func:`normalise_silhouettes` (``Framing.normalise``), whose per-frame similarity
:func:`normalisation_transforms` (``Framing.transforms``) maps tracked skeletons back onto the video.

This module uses numpy and OpenCV only and never imports torch: the torch-free ONNX runtime uses it too.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from torchsil.runtime.checks import as_bool_masks, check_pair
from torchsil.runtime.checks import check_array as _check_array
from torchsil.runtime.checks import check_param as _check_param

__all__ = ["Framing", "FramingError", "measure_framing", "normalisation_transforms", "normalise_silhouettes"]


class FramingError(ValueError):
    """A stored framing (model.pt's or meta.json's ``"framing"``) is missing a field or out of range."""


@dataclass(frozen=True)
class Framing:
    """Where a silhouette sits in the square image the descriptors see, as fractions of the image side.

    Attributes:
        fill: bounding-box height / image height, in (0, 1].
        centre_u: centroid column (pixel-centre convention) / image width, in [0, 1].
        centre_v: bounding-box centre row / image height, in [0, 1].
        size: the side of the square image in pixels (the training camera's), at least 8.

    >>> fr = Framing(fill=0.75, centre_u=0.5, centre_v=0.52, size=96)
    >>> Framing.from_json(fr.to_json()) == fr
    True
    >>> fr.normalise(np.ones((1, 40, 20), bool)).shape
    (1, 96, 96)
    """

    fill: float = 0.8
    centre_u: float = 0.5
    centre_v: float = 0.5
    size: int = 128

    @property
    def centre(self) -> tuple[float, float]:
        """``(centre_u, centre_v)``, as :func:`normalise_silhouettes` takes it."""
        return (self.centre_u, self.centre_v)

    def normalise(self, masks: Any, found: Any | None = None) -> np.ndarray:
        """:func:`normalise_silhouettes` with this framing: ``[T, H, W]`` → bool ``[T, size, size]``."""
        return normalise_silhouettes(masks, found, self.size, self.fill, centre=self.centre)

    def transforms(self, masks: Any, found: Any | None = None) -> np.ndarray:
        """:func:`normalisation_transforms` with this framing: ``[T, H, W]`` → ``[T, 2, 3]`` (NaN where not found)."""
        return normalisation_transforms(masks, found, self.size, self.fill, centre=self.centre)

    def to_json(self) -> dict:
        """The framing as stored in ``model.pt`` and ``meta.json``: ``{"fill", "centre_u", "centre_v", "size"}``."""
        return {"fill": float(self.fill), "centre_u": float(self.centre_u), "centre_v": float(self.centre_v),
                "size": int(self.size)}

    @classmethod
    def from_json(cls, data: Any, source: str = "framing") -> "Framing":
        """The inverse of :meth:`to_json`, every field checked.

        Raises:
            FramingError: not a dict, a field missing or not a number, or a value out of range; the message names
            ``source`` and the field.
        """
        if not isinstance(data, dict):
            raise FramingError(f"{source} must be a dict with fill, centre_u, centre_v and size, got "
                               f"{type(data).__name__}")
        values = {}
        for key, low, high in (("fill", 0.0, 1.0), ("centre_u", 0.0, 1.0), ("centre_v", 0.0, 1.0),
                               ("size", 8, None)):
            if key not in data:
                raise FramingError(f"{source} lacks the field '{key}'")
            v = data[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise FramingError(f"{source} '{key}' must be a finite number, got {v!r}")
            if v < low or (high is not None and v > high) or (key == "fill" and v == 0):
                raise FramingError(f"{source} '{key}' = {v!r} is out of range")
            values[key] = v
        if int(values["size"]) != values["size"]:
            raise FramingError(f"{source} 'size' must be a whole number of pixels, got {values['size']!r}")
        return cls(float(values["fill"]), float(values["centre_u"]), float(values["centre_v"]), int(values["size"]))


def _box_rows_centroid(m: np.ndarray) -> tuple[float, float, float] | None:
    """(top edge, bottom edge, centroid column) of a nonempty mask in continuous pixel coordinates."""
    ys = np.flatnonzero(m.any(axis=1))
    if ys.size == 0:
        return None
    cx = float(np.nonzero(m)[1].mean()) + 0.5
    return float(ys[0]), float(ys[-1] + 1), cx


def measure_framing(masks: Any) -> Framing:
    """The median framing of a set of (rendered) silhouettes, for :func:`normalise_silhouettes` to reproduce.

    Args:
        masks: bool/uint8 masks, e.g. training renders; empty masks are ignored.

    Returns:
        the per-frame medians of box height, centroid column and box-centre row, as fractions of the image, with
        ``size`` the masks' height (training renders are square).

    Shape:
        ``[T, H, W]`` → :class:`Framing`.

    Raises:
        ValueError: every mask is empty.
    """
    masks = as_bool_masks(masks, "masks")
    H, W = masks.shape[1:]
    stats = [s for s in (_box_rows_centroid(m) for m in masks) if s is not None]
    if not stats:
        raise ValueError("'masks' must hold at least one nonempty silhouette, got only empty ones")
    a = np.array(stats)  # [n, 3]
    return Framing(fill=float(np.median(a[:, 1] - a[:, 0]) / H), centre_u=float(np.median(a[:, 2]) / W),
                   centre_v=float(np.median(0.5 * (a[:, 0] + a[:, 1])) / H), size=int(H))


def _found_array(found: Any, T: int, masks: np.ndarray) -> np.ndarray:
    if found is None:
        return masks.reshape(T, -1).any(axis=1)
    if not isinstance(found, np.ndarray) and hasattr(found, "detach"):
        found = found.detach().cpu().numpy()
    _check_array(found, "found", [T], (np.bool_,))
    return found


def normalisation_transforms(masks: Any, found: Any | None = None, size: int = 128, fill: float = 0.8, *,
                             centre: tuple[float, float] = (0.5, 0.5)) -> np.ndarray:
    """The per-frame similarity :func:`normalise_silhouettes` applies: full-frame → normalised pixel coordinates.

    In continuous pixel coordinates (pixel centres at ``i + 0.5``), ``u' = s·u + t_u`` and ``v' = s·v + t_v``
    with ``s = fill · size / box height``, chosen so that the centroid column goes to ``centre[0] · size`` and the
    box-centre row to ``centre[1] · size``. The inverse maps tracked, projected skeletons back onto the video.

    Args:
        masks, found, size, fill, centre: as :func:`normalise_silhouettes`.

    Returns:
        float64 ``[[s, 0, t_u], [0, s, t_v]]`` per frame; NaN where the frame is not found or its mask is empty.

    Shape:
        masks ``[T, H, W]``, found ``[T]`` → ``[T, 2, 3]``.
    """
    masks = as_bool_masks(masks, "masks")
    T = masks.shape[0]
    found = _found_array(found, T, masks)
    _check_param("size", size, kind=int, low=4)
    _check_param("fill", fill, kind=(int, float), low=0.0, high=1.0, low_open=True)
    cu, cv = check_pair("centre", centre, 0.0, 1.0, ordered=False)
    out = np.full((T, 2, 3), np.nan)
    for t in range(T):
        box = _box_rows_centroid(masks[t]) if found[t] else None
        if box is None:
            continue
        y0, y1, cx = box  # pixel edges and the centroid column
        s = fill * size / (y1 - y0)
        out[t] = [[s, 0.0, cu * size - s * cx], [0.0, s, cv * size - s * 0.5 * (y0 + y1)]]
    return out


def normalise_silhouettes(masks: Any, found: Any | None = None, size: int = 128, fill: float = 0.8, *,
                          centre: tuple[float, float] = (0.5, 0.5)) -> np.ndarray:
    """Reframe full-frame silhouettes the way the renderer frames training silhouettes.

    Each found silhouette is scaled (same factor in u and v) so that its bounding-box height is ``fill · size``,
    and translated so that its centroid column lies at ``centre[0] · size`` and its bounding-box centre row at
    ``centre[1] · size`` (default: the image centre). The training renders (:mod:`torchsil.render.dataset` with
    :class:`torchsil.render.camera.Camera`) instead scale a body of fixed *standing* stature to ``Camera.fill`` at the
    target's depth and aim the camera at a point that moves with the root, so a pose's silhouette height and
    place vary with the pose. :func:`measure_framing` on training renders gives the ``fill`` and ``centre`` that
    reproduce their median framing (training measures it once on the model's mean pose and stores it in the model).
    Residual difference: in the renders a crouching or striding pose is shorter and sits where its root puts
    it; here every silhouette is exactly ``fill`` tall at the median place. The descriptor is translation
    invariant and its radii scale with the silhouette's height, so what has to match is the rasterisation scale
    (pixels per body height), and it does to within the pose's height variation (a few per cent).
    :func:`normalisation_transforms` gives the similarity per frame. Resampling: the mask is low-pass filtered
    before a downscale (Gaussian, σ = 0.5 / s input pixels for a scale s < 1), warped bilinearly and thresholded
    at 0.5, which approximates the renderer's point sampling at pixel centres of the ideal shape.

    Args:
        masks: bool/uint8 full-frame masks (numpy array, or a CPU tensor).
        found: bool per frame; frames not found (or with empty masks) give all-False output. ``None``: every
            frame with a nonempty mask.
        size: output side length in pixels (square, as the renderer's default 128 × 128).
        fill: silhouette height as a fraction of ``size``.
        centre: ``(u, v)`` fractions of ``size`` for the centroid column and the box-centre row.

    Returns:
        bool masks ``[T, size, size]``.

    Shape:
        masks ``[T, H, W]``, found ``[T]`` → ``[T, size, size]``.
    """
    transforms = normalisation_transforms(masks, found, size, fill, centre=centre)  # checks every argument
    masks = as_bool_masks(masks, "masks")
    out = np.zeros((masks.shape[0], size, size), dtype=bool)
    for t in np.flatnonzero(np.isfinite(transforms[:, 0, 0])):
        s, tu, tv = transforms[t, 0, 0], transforms[t, 0, 2], transforms[t, 1, 2]
        src = masks[t].astype(np.float32)
        if s < 1.0:
            sigma = 0.5 / s
            src = cv2.GaussianBlur(src, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_CONSTANT)
        # OpenCV indexes pixel centres at integers: x_cv = u − 0.5, so x'_cv = s·x_cv + (t_u + 0.5·s − 0.5)
        M = np.array([[s, 0.0, tu + 0.5 * s - 0.5], [0.0, s, tv + 0.5 * s - 0.5]], dtype=np.float64)
        warped = cv2.warpAffine(src, M, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=0.0)
        out[t] = warped >= 0.5
    return out
