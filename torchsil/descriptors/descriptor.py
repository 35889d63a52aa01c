"""The silhouette descriptor z (paper §2): outline points → shape contexts → soft-quantised histogram.

``SilhouetteDescriptor`` = :class:`~torchsil.descriptors.shape_context.ShapeContext` ∘
:class:`~torchsil.descriptors.soft_histogram.SoftHistogram`, from points and their validity mask to z [B, K]; it
exports to ONNX from ``(points, valid)`` with a dynamic batch and a dynamic number of points.
:func:`fit_descriptor` builds one from training outlines: shape contexts of (a sample of) the training
points, a k-means codebook, and σ from the median nearest-centre distance.

Saving: ``desc.config`` holds every constructor setting (plain Python numbers) and the centres are the
only buffer, so ``SilhouetteDescriptor(state_dict["soft_histogram.centres"], **config)`` rebuilds it.
"""
from __future__ import annotations

import time

import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from torchsil._checks import check_param, check_shape
from torchsil.descriptors.codebook import assign, fit_codebook
from torchsil.descriptors.contour import DEFAULT_N_POINTS, outline_points_batch
from torchsil.descriptors.shape_context import DEFAULT_BLOCK, N_ANGULAR, N_RADIAL, R_INNER, R_OUTER, ShapeContext, check_sizes
from torchsil.descriptors.soft_histogram import DEFAULT_N_NEIGHBOURS, DEFAULT_SIGMA_SCALE, SoftHistogram

__all__ = ["SilhouetteDescriptor", "fit_descriptor"]


class SilhouetteDescriptor(nn.Module):
    """Points (+ validity) → z: shape contexts (paper §2) softly voted into a K-centre codebook.

    Args:
        centres (Tensor[K, R·A]): codebook centres.
        sigma: Gaussian vote width (shape-context units).
        n_neighbours: centres each point votes into.
        n_points: outline points per silhouette the descriptor was fitted with (used by :meth:`from_masks`).
        n_radial, n_angular, r_inner, r_outer, block: shape-context settings, as
            :func:`torchsil.descriptors.shape_context.shape_context`.

    Shape:
        ``forward(points [B, N, 2], valid [B, N]) → z [B, K]``; any N works (z does not depend on N).

    Example:
        >>> desc = SilhouetteDescriptor(torch.rand(8, 60), sigma=0.1, n_neighbours=3)
        >>> desc(torch.rand(2, 50, 2) * 100, torch.ones(2, 50, dtype=torch.bool)).shape
        torch.Size([2, 8])
    """

    def __init__(self, centres: Tensor, *, sigma: float, n_neighbours: int = DEFAULT_N_NEIGHBOURS,
                 n_points: int = DEFAULT_N_POINTS, n_radial: int = N_RADIAL, n_angular: int = N_ANGULAR,
                 r_inner: float = R_INNER, r_outer: float = R_OUTER, block: int | None = DEFAULT_BLOCK) -> None:
        super().__init__()
        check_param("n_points", n_points, kind=int, low=1)
        self.shape_context = ShapeContext(n_radial, n_angular, r_inner, r_outer, block)
        check_shape(centres, "centres", ["K", self.shape_context.n_bins])
        self.soft_histogram = SoftHistogram(centres, sigma=sigma, n_neighbours=n_neighbours)
        self.n_points = n_points

    @property
    def k(self) -> int:
        """Length K of z."""
        return self.soft_histogram.k

    @property
    def config(self) -> dict:
        """Every constructor setting except the centres (plain numbers, for saving beside the state dict)."""
        sc = self.shape_context
        return {"sigma": self.soft_histogram.sigma, "n_neighbours": self.soft_histogram.n_neighbours,
                "n_points": self.n_points, "n_radial": sc.n_radial, "n_angular": sc.n_angular,
                "r_inner": sc.r_inner, "r_outer": sc.r_outer, "block": sc.block}

    def forward(self, points: Tensor, valid: Tensor | None = None) -> Tensor:
        """z of each silhouette (paper §2).

        Args:
            points (Tensor[B, N, 2]): outline points ``(u, v)`` in pixels; z follows their dtype and device.
            valid (Tensor[B, N] | None): bool, False for padding; a silhouette without valid points gets z = 0.

        Returns:
            Tensor[B, K]: z, summing to 1 per non-empty silhouette.
        """
        sc = self.shape_context(points, valid)  # [B, N, R·A]
        return self.soft_histogram(sc, valid)  # [B, K]

    def from_masks(self, masks, n_points: int | None = None) -> tuple[Tensor, Tensor]:
        """z straight from binary masks (outline points by :func:`torchsil.descriptors.contour.outline_points_batch`).

        Args:
            masks: ``[B, H, W]`` numpy array or tensor (nonzero = foreground).
            n_points: outline points per mask (default: :attr:`n_points`).

        Returns:
            z (Tensor[B, K]): float32, on the masks' device (CPU for numpy); zeros for empty masks.
            empty (Tensor[B]): bool, True where the mask had no usable outline.
        """
        n = self.n_points if n_points is None else n_points
        check_param("n_points", n, kind=int, low=1)
        points, valid, empty = outline_points_batch(masks, n)
        return self(points, valid), empty

    def extra_repr(self) -> str:
        return f"n_points={self.n_points}"


def fit_descriptor(points: Tensor, valid: Tensor | None = None, *, k: int = 100, seed: int = 0,
                   n_neighbours: int = DEFAULT_N_NEIGHBOURS, sigma: float | None = None,
                   sigma_scale: float = DEFAULT_SIGMA_SCALE, n_radial: int = N_RADIAL, n_angular: int = N_ANGULAR,
                   r_inner: float = R_INNER, r_outer: float = R_OUTER, max_samples: int | None = 100_000,
                   max_iter: int = 100, tol: float = 1e-4, n_init: int = 1, batch_size: int = 256,
                   progress: bool = True) -> tuple[SilhouetteDescriptor, dict]:
    """Fit the descriptor's codebook on training outlines (paper §2: k-means, 100 centres).

    Shape contexts of all valid training points are computed batch by batch; a seeded random subset of
    ``max_samples`` of them (all when fewer) is kept for k-means and for σ.

    Args:
        points (Tensor[M, N, 2]): training outline points (e.g. from ``outline_points_batch``).
        valid (Tensor[M, N] | None): bool validity; None: all valid.
        k: codebook size K.
        seed: seeds the shape-context subsample and k-means.
        n_neighbours: centres each point votes into.
        sigma: vote width; None sets ``sigma_scale ×`` the median distance from the sampled shape contexts
            to their nearest centre.
        sigma_scale: see ``sigma``.
        n_radial, n_angular, r_inner, r_outer: shape-context settings.
        max_samples, max_iter, tol, n_init: k-means settings (:func:`torchsil.descriptors.codebook.fit_codebook`).
        batch_size: silhouettes per shape-context batch.
        progress: tqdm bars for the shape contexts and k-means.

    Returns:
        descriptor (SilhouetteDescriptor): on ``points``' device, centres in its dtype, ``n_points = N``.
        info (dict): the k-means info plus ``sigma``, ``median_nn_distance``, ``n_shape_contexts`` (valid
        points seen), ``seconds_shape_context`` and ``seconds_kmeans``.

    Shape:
        ``[M, N, 2]``, ``[M, N]`` → a descriptor with centres ``[K, R·A]``.
    """
    dims = check_shape(points, "points", ["M", "N", 2])
    if not points.is_floating_point():
        raise TypeError(f"'points' must be a floating-point tensor, got {points.dtype} instead")
    if valid is None:
        valid = torch.ones(points.shape[:2], dtype=torch.bool, device=points.device)
    check_sizes(valid, "valid", ["M", "N"], points.shape[:2], "points")
    if valid.dtype != torch.bool:
        raise TypeError(f"'valid' must be a bool tensor, got {valid.dtype} instead")
    check_param("batch_size", batch_size, kind=int, low=1)
    check_param("sigma_scale", sigma_scale, kind=(int, float), low=0.0, low_open=True)
    if sigma is not None:
        check_param("sigma", sigma, kind=(int, float), low=0.0, low_open=True)
    check_param("n_neighbours", n_neighbours, kind=int, low=1, high=k)
    if max_samples is not None:
        check_param("max_samples", max_samples, kind=int, low=k)
    n_valid = int(valid.sum())
    if n_valid < k:
        raise ValueError(f"'valid' must mark at least k = {k} points to fit a codebook, got {n_valid} instead")
    sc_module = ShapeContext(n_radial, n_angular, r_inner, r_outer)
    # choose the sampled points up front (flat order of the valid points), so memory stays at max_samples rows
    gen = torch.Generator().manual_seed(seed)
    keep = torch.ones(n_valid, dtype=torch.bool)
    if max_samples is not None and n_valid > max_samples:
        keep = torch.zeros(n_valid, dtype=torch.bool)
        keep[torch.randperm(n_valid, generator=gen)[:max_samples]] = True
    keep = keep.to(points.device)
    t0 = time.perf_counter()
    rows, offset = [], 0
    for s in tqdm(range(0, dims["M"], batch_size), desc="shape contexts", disable=not progress, leave=False):
        p, v = points[s:s + batch_size], valid[s:s + batch_size]
        sc = sc_module(p, v)[v]  # [valid in batch, R·A] in flat order
        rows.append(sc[keep[offset:offset + sc.shape[0]]])
        offset += sc.shape[0]
    x = torch.cat(rows)  # [samples, R·A]
    t1 = time.perf_counter()
    centres, info = fit_codebook(x, k, seed=seed, max_iter=max_iter, tol=tol, n_init=n_init, max_samples=None,
                                 progress=progress)
    t2 = time.perf_counter()
    _, d2 = assign(x, centres)
    median_nn = float(d2.clamp(min=0).sqrt().median())
    if sigma is None:
        if median_nn <= 0:
            raise ValueError("cannot set sigma from the data: the median nearest-centre distance is 0 "
                             "(fewer distinct shape contexts than k); pass 'sigma' explicitly")
        sigma = sigma_scale * median_nn
    desc = SilhouetteDescriptor(centres, sigma=float(sigma), n_neighbours=n_neighbours, n_points=dims["N"],
                                n_radial=n_radial, n_angular=n_angular, r_inner=r_inner, r_outer=r_outer)
    info.update(sigma=float(sigma), median_nn_distance=median_nn, n_shape_contexts=n_valid,
                seconds_shape_context=t1 - t0, seconds_kmeans=t2 - t1)
    return desc.to(points.device), info
