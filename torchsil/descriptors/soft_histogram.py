"""Soft vector quantisation of shape contexts into a silhouette histogram z (paper §2).

"The shape context distributions of all edge points on a silhouette are reduced to 100-D histograms by
vector quantizing the 60-D shape context space using Gaussian weights to vote softly into the few histogram
centres nearest to the contexts." Each shape context s votes into its ``n_neighbours`` nearest centres c_k
with weights ``exp(−‖s − c_k‖² / 2σ²)``, normalised to sum 1 per point; the votes of a silhouette's valid
points are summed and divided by their number, so z sums to 1 (0 for a silhouette without valid points)
and does not depend on how many points were sampled. Histograms are then compared with plain Euclidean
distance (the softening is what makes that reasonable).

Choice of σ and n_neighbours: :func:`torchsil.descriptors.descriptor.fit_descriptor` sets σ to ``sigma_scale`` times
the median distance from a training shape context to its nearest centre, so σ follows the codebook's
scale. The defaults, σ = 0.5 × that distance and 5 neighbours, come from the study in ``docs/robustness.md``
(``benchmarks/robustness.py``, σ ∈ {0.25, 0.5, 1, 2} × 1-20 neighbours on rendered DeepMimic walks): they
gave the best nearest-neighbour pose retrieval on clean test views at other azimuths (68 % vs 67 % at σ = 1
and 64 % for hard assignment), retrieval under corruption within a point of the best (38.5 % vs 39.4 %;
28-34 % at σ ≥ 1 with 5 or more neighbours) and, with 10-20 neighbours, the lowest corruption-to-pose
distance ratio (0.77-0.79 vs 0.81 for hard assignment). Wider votes blur z; narrower ones tend to hard
assignment, which the paper's soft voting exists to avoid.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from torchsil._checks import check_param, check_shape
from torchsil.descriptors.shape_context import check_sizes

__all__ = ["soft_histogram", "SoftHistogram", "squared_distances", "DEFAULT_N_NEIGHBOURS", "DEFAULT_SIGMA_SCALE"]

DEFAULT_N_NEIGHBOURS = 5  # centres each shape context votes into ("the few nearest"); see docs/robustness.md
DEFAULT_SIGMA_SCALE = 0.5  # σ / median nearest-centre distance of training shape contexts; see docs/robustness.md


def squared_distances(x: Tensor, centres: Tensor) -> Tensor:
    """Squared Euclidean distances ``‖x − c‖²`` by the expansion ``‖x‖² − 2 x·c + ‖c‖²`` (clamped at 0).

    Args:
        x (Tensor[..., D]): vectors.
        centres (Tensor[K, D]): centres, same dtype and device as ``x``.

    Returns:
        Tensor[..., K]: squared distances.
    """
    flat = x.reshape(-1, x.shape[-1])  # [M, D]
    c2 = (centres * centres).sum(-1)  # [K]
    d2 = torch.addmm(c2[None, :], flat, centres.T, alpha=-2.0)  # [M, K] ‖c‖² − 2 x·c in one pass
    d2 = d2 + (flat * flat).sum(-1, keepdim=True)
    return d2.clamp_(min=0.0).reshape(*x.shape[:-1], centres.shape[0])  # [..., K]


def _check_settings(sigma, n_neighbours, k: int) -> None:
    check_param("sigma", sigma, kind=(int, float), low=0.0, low_open=True)
    check_param("n_neighbours", n_neighbours, kind=int, low=1, high=k)


def soft_histogram(sc: Tensor, centres: Tensor, valid: Tensor | None = None, *, sigma: float,
                   n_neighbours: int = DEFAULT_N_NEIGHBOURS) -> Tensor:
    """Soft-quantised histogram z of a silhouette's shape contexts (paper §2).

    Args:
        sc (Tensor[B, N, D]): shape contexts of the outline points (float).
        centres (Tensor[K, D]): codebook centres (cast to ``sc``'s dtype and device).
        valid (Tensor[B, N] | None): bool, False for padding points, which do not vote; None: all valid.
        sigma: width σ of the Gaussian votes, in shape-context units.
        n_neighbours: number of nearest centres each point votes into.

    Returns:
        Tensor[B, K]: z, summing to 1 for a silhouette with valid points, all zero otherwise.

    Shape:
        ``[B, N, D]``, ``[K, D]``, ``[B, N]`` → ``[B, K]``.

    Example:
        >>> c = torch.tensor([[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]])
        >>> soft_histogram(torch.tensor([[[0.0, 0.0], [0.9, 0.0]]]), c, sigma=0.5, n_neighbours=2).round(decimals=3)
        tensor([[0.5240, 0.4760, 0.0000]])
    """
    check_shape(sc, "sc", ["B", "N", "D"])
    check_shape(centres, "centres", ["K", "D"])
    if centres.shape[1] != sc.shape[2]:
        raise ValueError(f"'centres' must have shape [K, {sc.shape[2]}] to match 'sc', got {list(centres.shape)} instead")
    if not sc.is_floating_point():
        raise TypeError(f"'sc' must be a floating-point tensor, got {sc.dtype} instead")
    if valid is None:
        valid = torch.ones(sc.shape[:2], dtype=torch.bool, device=sc.device)
    check_sizes(valid, "valid", ["B", "N"], sc.shape[:2], "sc")
    if valid.dtype != torch.bool:
        raise TypeError(f"'valid' must be a bool tensor, got {valid.dtype} instead")
    _check_settings(sigma, n_neighbours, centres.shape[0])
    B, N, _ = sc.shape
    K = centres.shape[0]
    c = centres.to(device=sc.device, dtype=sc.dtype)
    d2 = squared_distances(sc, c)  # [B, N, K]
    near_d2, near = torch.topk(d2, n_neighbours, dim=-1, largest=False)  # [B, N, n] ascending
    # exp(−(d² − d²_min) / 2σ²): the same votes after normalisation, without underflow far from all centres
    w = torch.exp((near_d2[..., :1] - near_d2) * (0.5 / float(sigma) ** 2))  # [B, N, n], w[..., 0] = 1
    w = w / w.sum(-1, keepdim=True) * valid[..., None].to(sc.dtype)  # [B, N, n] per-point votes sum to 1
    z = torch.zeros(B, K, dtype=sc.dtype, device=sc.device)
    z = z.scatter_add(1, near.reshape(B, N * n_neighbours), w.reshape(B, N * n_neighbours))  # [B, K]
    return z / valid.sum(1, keepdim=True).clamp(min=1).to(sc.dtype)


class SoftHistogram(nn.Module):
    """Module shell around :func:`soft_histogram`: the centres are a buffer, σ and n_neighbours settings.

    Args:
        centres (Tensor[K, D]): codebook centres (from :func:`torchsil.descriptors.codebook.fit_codebook`).
        sigma: Gaussian vote width.
        n_neighbours: centres each point votes into.

    Shape:
        ``forward(sc [B, N, D], valid [B, N] | None) → z [B, K]``.
    """

    centres: Tensor

    def __init__(self, centres: Tensor, *, sigma: float, n_neighbours: int = DEFAULT_N_NEIGHBOURS) -> None:
        super().__init__()
        check_shape(centres, "centres", ["K", "D"])
        if not centres.is_floating_point():
            raise TypeError(f"'centres' must be a floating-point tensor, got {centres.dtype} instead")
        _check_settings(sigma, n_neighbours, centres.shape[0])
        self.register_buffer("centres", centres.detach().clone())
        self.sigma = float(sigma)
        self.n_neighbours = n_neighbours

    @property
    def k(self) -> int:
        """Number of centres K (the length of z)."""
        return self.centres.shape[0]

    def forward(self, sc: Tensor, valid: Tensor | None = None) -> Tensor:
        return soft_histogram(sc, self.centres, valid, sigma=self.sigma, n_neighbours=self.n_neighbours)

    def extra_repr(self) -> str:
        return f"k={self.k}, dim={self.centres.shape[1]}, sigma={self.sigma:.4g}, n_neighbours={self.n_neighbours}"
