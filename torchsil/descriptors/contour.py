"""Outline points of a binary silhouette (paper §2: "edge points on the silhouette outline are sampled").

A mask's outline is its outer contour plus the contours of its holes (``cv2.findContours`` with
``RETR_CCOMP`` and ``CHAIN_APPROX_NONE``: every boundary pixel, outer boundaries and hole boundaries).
Contours are treated as closed polygons through the boundary pixels' centres. The ``n_points`` samples are
spaced evenly by arc length over the *total* outline length, so each contour receives points in proportion
to its length (a hole with a tenth of the outline gets about a tenth of the points).

Rules (documented because the tracker depends on them):

- **Specks.** A contour is ignored when its closed length is below ``min_contour_length`` pixels
  (default 10: this drops blobs of up to 3 × 3 pixels, whose contour is 8 px long, and holes of up to
  2 × 2 pixels, 9.7 px) or below ``min_contour_fraction`` (default 2 %) of the longest contour's length
  (for a person 110 px tall, whose outline is 300-450 px long, that is 6-9 px).
- **Empty.** A mask is *empty* when it has fewer than ``min_area`` foreground pixels (default 16) or no
  contour survives the speck rule. :func:`outline_points` raises :class:`EmptySilhouetteError` for it;
  :func:`outline_points_batch` returns an explicit ``empty`` flag instead (points 0, valid all False), so
  a tracker can coast on that frame.

Coordinates are pixels ``(u, v) = (column, row)``, row 0 at the top of the image.
"""
from __future__ import annotations

import torch
from torch import Tensor

# the numpy/OpenCV core lives in torchsil.runtime.outline (torch-free, shared with the ONNX Runtime tracker)
from torchsil.runtime.outline import DEFAULT_N_POINTS, _as_mask_array, _check_rules, _outline_batch, _sample_outline

__all__ = ["EmptySilhouetteError", "outline_points", "outline_points_batch", "DEFAULT_N_POINTS"]


class EmptySilhouetteError(ValueError):
    """The mask has no usable foreground (too few pixels, or only specks): no outline to sample."""


def outline_points(mask, n_points: int = DEFAULT_N_POINTS, *, min_area: int = 16,
                   min_contour_length: float = 10.0, min_contour_fraction: float = 0.02) -> Tensor:
    """Sample ``n_points`` points evenly along a silhouette's outline (outer contour and holes).

    Implements the edge-point sampling of paper §2. See the module docstring for the speck and empty rules.

    Args:
        mask: binary silhouette, numpy array or tensor; nonzero = foreground.
        n_points: number of points N to sample.
        min_area: fewest foreground pixels for a non-empty mask.
        min_contour_length: contours shorter than this (pixels) are specks and ignored.
        min_contour_fraction: contours shorter than this fraction of the longest contour are ignored.

    Returns:
        points (Tensor[N, 2]): float32 pixel coordinates ``(u, v)``, on the mask's device for a tensor input.

    Raises:
        EmptySilhouetteError: the mask is empty under the rules above.

    Shape:
        mask ``[H, W]`` → ``[N, 2]``.

    Example:
        >>> import numpy as np
        >>> m = np.zeros((32, 32), np.uint8); m[8:24, 12:20] = 1
        >>> outline_points(m, 10).shape
        torch.Size([10, 2])
    """
    _check_rules(n_points, min_area, min_contour_length, min_contour_fraction)
    arr, device = _as_mask_array(mask, "mask", 2)
    pts = _sample_outline(arr, n_points, min_area, min_contour_length, min_contour_fraction)
    if pts is None:
        raise EmptySilhouetteError(
            f"'mask' has no usable outline: {int(arr.sum())} foreground pixels (need at least {min_area}) "
            f"and contours shorter than {min_contour_length} px or {min_contour_fraction:.0%} of the longest "
            f"are ignored")
    return torch.as_tensor(pts, dtype=torch.float32, device=device)


def outline_points_batch(masks, n_points: int = DEFAULT_N_POINTS, *, min_area: int = 16,
                         min_contour_length: float = 10.0, min_contour_fraction: float = 0.02
                         ) -> tuple[Tensor, Tensor, Tensor]:
    """Outline points for a batch of masks, with an explicit ``empty`` flag instead of an error.

    Args:
        masks: binary silhouettes, numpy array or tensor ``[B, H, W]``.
        n_points, min_area, min_contour_length, min_contour_fraction: as :func:`outline_points`.

    Returns:
        points (Tensor[B, N, 2]): float32 ``(u, v)``; zeros for empty masks.
        valid (Tensor[B, N]): bool; all True for a non-empty mask, all False for an empty one.
        empty (Tensor[B]): bool; True where the mask is empty (the tracker coasts on those frames).

    Shape:
        masks ``[B, H, W]`` → ``[B, N, 2]``, ``[B, N]``, ``[B]``.
    """
    _check_rules(n_points, min_area, min_contour_length, min_contour_fraction)
    arr, device = _as_mask_array(masks, "masks", 3)
    points, valid, empty = _outline_batch(arr, n_points, min_area, min_contour_length, min_contour_fraction)
    return (torch.as_tensor(points, device=device), torch.as_tensor(valid, device=device),
            torch.as_tensor(empty, device=device))
