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

import cv2
import numpy as np
import torch
from torch import Tensor

from torchsil._checks import check_param

__all__ = ["EmptySilhouetteError", "outline_points", "outline_points_batch", "DEFAULT_N_POINTS"]

DEFAULT_N_POINTS = 400  # the follow-up PAMI paper samples 400-500 edge points per silhouette


class EmptySilhouetteError(ValueError):
    """The mask has no usable foreground (too few pixels, or only specks): no outline to sample."""


def _as_mask_array(mask, name: str, ndim: int) -> tuple[np.ndarray, torch.device | None]:
    """A contiguous uint8 0/1 array from a numpy array or tensor; also the tensor's device (None for numpy)."""
    device = None
    if isinstance(mask, Tensor):
        device = mask.device
        arr = mask.detach().cpu().numpy()
    elif isinstance(mask, np.ndarray):
        arr = mask
    else:
        raise TypeError(f"'{name}' must be a numpy array or a torch.Tensor, got {type(mask).__name__} instead")
    if arr.ndim != ndim:
        want = "[H, W]" if ndim == 2 else "[B, H, W]"
        raise ValueError(f"'{name}' must have shape {want}, got {list(arr.shape)} instead")
    if arr.dtype != np.bool_ and not np.issubdtype(arr.dtype, np.number):
        raise TypeError(f"'{name}' must hold booleans or numbers, got dtype {arr.dtype} instead")
    return np.ascontiguousarray(arr != 0, dtype=np.uint8), device


def _sample_outline(mask_u8: np.ndarray, n_points: int, min_area: int, min_contour_length: float,
                    min_contour_fraction: float) -> np.ndarray | None:
    """``n_points`` evenly spaced outline points [N, 2] (float64, (u, v)), or None for an empty mask."""
    if int(mask_u8.sum()) < min_area:
        return None
    contours, _ = cv2.findContours(mask_u8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    polys, lengths = [], []
    for c in contours:
        p = c.reshape(-1, 2).astype(np.float64)  # [L, 2] (u, v) boundary pixel centres
        seg = np.roll(p, -1, axis=0) - p  # closed polygon: last point joins the first
        length = float(np.sqrt((seg ** 2).sum(1)).sum())
        polys.append(p)
        lengths.append(length)
    if not polys:
        return None
    longest = max(lengths)
    keep = [i for i, L in enumerate(lengths)
            if L >= min_contour_length and L >= min_contour_fraction * longest]
    if not keep:
        return None
    starts, vecs, seg_len = [], [], []
    for i in keep:
        p = polys[i]
        seg = np.roll(p, -1, axis=0) - p  # [L, 2]
        sl = np.sqrt((seg ** 2).sum(1))  # [L]
        nz = sl > 0
        starts.append(p[nz])
        vecs.append(seg[nz])
        seg_len.append(sl[nz])
    starts_a = np.concatenate(starts)  # [S, 2]
    vecs_a = np.concatenate(vecs)  # [S, 2]
    seg_len_a = np.concatenate(seg_len)  # [S]
    ends = np.cumsum(seg_len_a)  # [S] arc length at each segment's end, contours one after another
    total = ends[-1]
    s = (np.arange(n_points, dtype=np.float64) + 0.5) * (total / n_points)  # [N] evenly spaced, mid-step
    idx = np.minimum(np.searchsorted(ends, s, side="right"), len(ends) - 1)  # [N] segment holding s
    t = (s - (ends[idx] - seg_len_a[idx])) / seg_len_a[idx]  # [N] position inside the segment, [0, 1)
    return starts_a[idx] + t[:, None] * vecs_a[idx]  # [N, 2]


def _check_rules(n_points, min_area, min_contour_length, min_contour_fraction) -> None:
    check_param("n_points", n_points, kind=int, low=1)
    check_param("min_area", min_area, kind=int, low=1)
    check_param("min_contour_length", min_contour_length, kind=(int, float), low=0.0)
    check_param("min_contour_fraction", min_contour_fraction, kind=(int, float), low=0.0, high=1.0)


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
    B = arr.shape[0]
    points = np.zeros((B, n_points, 2), np.float32)
    empty = np.zeros(B, bool)
    for b in range(B):
        pts = _sample_outline(arr[b], n_points, min_area, min_contour_length, min_contour_fraction)
        if pts is None:
            empty[b] = True
        else:
            points[b] = pts
    valid = np.repeat(~empty[:, None], n_points, axis=1)
    return (torch.as_tensor(points, device=device), torch.as_tensor(valid, device=device),
            torch.as_tensor(empty, device=device))
