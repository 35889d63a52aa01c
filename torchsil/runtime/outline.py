"""Outline point sampling in numpy + OpenCV only (the torch-free core of :mod:`torchsil.descriptors.contour`).

This module never imports torch, so the ONNX Runtime tracker (:mod:`torchsil.runtime`) can sample outlines
exactly as training did: :mod:`torchsil.descriptors.contour` wraps these functions into tensors, and there is one
implementation of the rules below (paper §2: "edge points on the silhouette outline are sampled").

A mask's outline is its outer contour plus the contours of its holes (``cv2.findContours`` with
``RETR_CCOMP`` and ``CHAIN_APPROX_NONE``). Contours are closed polygons through the boundary pixels'
centres; the ``n_points`` samples are spaced evenly by arc length over the *total* outline length. The speck
and empty rules are documented in :mod:`torchsil.descriptors.contour`.

Coordinates are pixels ``(u, v) = (column, row)``, row 0 at the top of the image.
"""
from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from torchsil.runtime.checks import check_param

__all__ = ["sample_outline", "outline_points_array", "DEFAULT_N_POINTS"]

DEFAULT_N_POINTS = 400  # the follow-up PAMI paper samples 400-500 edge points per silhouette


def _is_tensor(x: Any) -> bool:
    """A torch.Tensor, recognised without importing torch (this module must stay torch-free)."""
    return type(x).__module__.split(".")[0] == "torch" and hasattr(x, "detach") and hasattr(x, "device")


def _as_mask_array(mask, name: str, ndim: int) -> tuple[np.ndarray, Any]:
    """A contiguous uint8 0/1 array from a numpy array or tensor; also the tensor's device (None for numpy)."""
    device = None
    if _is_tensor(mask):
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


def _check_rules(n_points, min_area, min_contour_length, min_contour_fraction) -> None:
    check_param("n_points", n_points, kind=int, low=1)
    check_param("min_area", min_area, kind=int, low=1)
    check_param("min_contour_length", min_contour_length, kind=(int, float), low=0.0)
    check_param("min_contour_fraction", min_contour_fraction, kind=(int, float), low=0.0, high=1.0)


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


def sample_outline(mask, n_points: int = DEFAULT_N_POINTS, *, min_area: int = 16,
                   min_contour_length: float = 10.0, min_contour_fraction: float = 0.02) -> np.ndarray | None:
    """Sample ``n_points`` points evenly along one silhouette's outline (outer contour and holes), in numpy.

    Implements the edge-point sampling of paper §2 (rules in :mod:`torchsil.descriptors.contour`).

    Args:
        mask: binary silhouette, numpy array (or tensor); nonzero = foreground.
        n_points: number of points N to sample.
        min_area: fewest foreground pixels for a non-empty mask.
        min_contour_length: contours shorter than this (pixels) are specks and ignored.
        min_contour_fraction: contours shorter than this fraction of the longest contour are ignored.

    Returns:
        ndarray[N, 2] float64 ``(u, v)`` pixel coordinates, or None when the mask is empty under the rules.

    Shape:
        mask ``[H, W]`` → ``[N, 2]``.

    Example:
        >>> m = np.zeros((32, 32), np.uint8); m[8:24, 12:20] = 1
        >>> sample_outline(m, 10).shape
        (10, 2)
    """
    _check_rules(n_points, min_area, min_contour_length, min_contour_fraction)
    arr, _ = _as_mask_array(mask, "mask", 2)
    return _sample_outline(arr, n_points, min_area, float(min_contour_length), float(min_contour_fraction))


def outline_points_array(masks, n_points: int = DEFAULT_N_POINTS, *, min_area: int = 16,
                         min_contour_length: float = 10.0, min_contour_fraction: float = 0.02
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outline points of a batch of masks, numpy in and out, with an explicit ``empty`` flag.

    :func:`torchsil.descriptors.contour.outline_points_batch` is this function with tensor outputs.

    Args:
        masks: binary silhouettes ``[B, H, W]``, numpy array (or tensor); nonzero = foreground.
        n_points, min_area, min_contour_length, min_contour_fraction: as :func:`sample_outline`.

    Returns:
        points (ndarray[B, N, 2]): float32 ``(u, v)``; zeros for empty masks.
        valid (ndarray[B, N]): bool; all True for a non-empty mask, all False for an empty one.
        empty (ndarray[B]): bool; True where the mask is empty (the tracker coasts on those frames).

    Shape:
        masks ``[B, H, W]`` → ``[B, N, 2]``, ``[B, N]``, ``[B]``.
    """
    _check_rules(n_points, min_area, min_contour_length, min_contour_fraction)
    arr, _ = _as_mask_array(masks, "masks", 3)
    return _outline_batch(arr, n_points, min_area, float(min_contour_length), float(min_contour_fraction))


def _outline_batch(arr: np.ndarray, n_points: int, min_area: int, min_contour_length: float,
                   min_contour_fraction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`outline_points_array` on an already checked uint8 ``[B, H, W]`` array."""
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
    return points, valid, empty

