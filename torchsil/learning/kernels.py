"""Squared distances for the Gaussian kernels (paper eq. 4), written once, with their two numerical paths.

``‖a_i − b_k‖²`` is the exponent of every kernel in torchsil: the tracker's φ_k (:mod:`torchsil.learning.regressor`),
the kernel widths and neighbours of the fit (:mod:`torchsil.learning.regressor_fit`), the RVR baseline
(:mod:`torchsil.learning.rvr`) and the exported step graphs (:mod:`torchsil.deploy.onnx_export`).

* **direct**: ``Σ_j (a_ij − b_kj)²`` through a [N, P, n] broadcast, exact in the input dtype; used while that
  broadcast has at most :data:`DIRECT_LIMIT` elements (tracking: N of a few).
* **expansion**: about the mean μ of the b_k, ``‖a − b‖²_ω = Σ_j ω_j a'_j² − a'·G_k − c_k`` with a' = a − μ,
  ``G = 2 ω ∘ (b − μ)ᵀ``, ``c_k = −Σ_j ω_j (b_kj − μ_j)²`` (:func:`fold_centres`): one matrix product, for large
  problems (fitting) and for graphs that must stay small (ONNX at batch 1). Its three terms cancel, so it runs in
  float64, where the cancellation is harmless, and centring keeps them small; a float32 expansion would lose ~1e-3
  of the exponent for |x| ~ 60 degrees, enough to move normalised kernel weights visibly.

``tests/learning/test_kernels.py`` holds the two paths against each other and against a loop.
"""
from __future__ import annotations

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape

__all__ = ["squared_distances", "fold_centres", "folded_log_kernel", "DIRECT_LIMIT", "CHUNK_ELEMENTS"]

#: at most this many elements in the broadcast [N, P, n] difference; larger problems use the expansion in float64
DIRECT_LIMIT = 1 << 22


def fold_centres(centres: Tensor, weights: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The constants of the expansion path for fixed centres, in float64 (module docstring).

    Args:
        centres: b_k. weights: ω, per dimension (default 1).

    Returns:
        μ [n], G [n, P], c [P], ω [n, 1].

    Shape:
        centres [P, n], weights [n] → ([n], [n, P], [P], [n, 1]).
    """
    n = check_shape(centres, "centres", ["P", "n"])["n"]
    V = centres.double()
    omega = torch.ones(n, dtype=torch.float64, device=V.device) if weights is None else weights.double().expand(n)
    mu = V.mean(0)  # [n]
    Vc = V - mu  # [P, n]
    return mu, 2.0 * omega[:, None] * Vc.T, -(omega * Vc * Vc).sum(1), omega[:, None]


def folded_log_kernel(u: Tensor, mu: Tensor, G: Tensor, c: Tensor, omega: Tensor) -> Tensor:
    """``−‖u − b_k‖²_ω`` from :func:`fold_centres`' constants, at most 0 (in the dtype of ``u`` and the constants).

    ``u'·G + c − (u' ∘ u') @ ω`` with u' = u − μ: the log of a Gaussian kernel of unit width, the form the
    exported graphs evaluate (:mod:`torchsil.deploy.onnx_export`).

    Shape:
        u [N, n], μ [n], G [n, P], c [P], ω [n, 1] → [N, P].
    """
    uc = u - mu  # [N, n]
    return (uc @ G + c - (uc * uc) @ omega).clamp(max=0.0)


def squared_distances(a: Tensor, b: Tensor, *, direct_limit: int = DIRECT_LIMIT) -> Tensor:
    """``‖a_i − b_k‖²``, accurate in the input dtype: direct at small size, the float64 expansion above it.

    Args:
        a: points. b: centres (same width, dtype and device).
        direct_limit: the largest N·P·n computed by the direct difference.

    Returns:
        the squared distances, in the dtype of ``a``, ≥ 0.

    Shape:
        a [N, n], b [P, n] → [N, P].

    Example:
        >>> a = torch.tensor([[0.0, 0.0], [3.0, 4.0]])
        >>> squared_distances(a, a)
        tensor([[ 0., 25.],
                [25.,  0.]])
        >>> squared_distances(a, a, direct_limit=0)  # the expansion path
        tensor([[ 0., 25.],
                [25.,  0.]])
    """
    n = check_shape(a, "a", ["N", "n"])["n"]
    check_shape(b, "b", ["P", n])
    check_param("direct_limit", direct_limit, kind=int, low=0)
    if a.shape[0] * b.shape[0] * n <= direct_limit:
        return ((a[:, None, :] - b[None]) ** 2).sum(-1)  # [N, P]
    mu, G, c, omega = fold_centres(b)
    out = torch.empty(a.shape[0], b.shape[0], dtype=a.dtype, device=a.device)  # [N, P]
    rows = _chunk_rows(b.shape[0]) if a.device.type == "cpu" else max(a.shape[0], 1)
    for i in range(0, a.shape[0], rows):  # row blocks: the float64 temporaries stay small (see _chunk_rows)
        out[i:i + rows] = 0.0 - folded_log_kernel(a[i:i + rows].double(), mu, G, c, omega)  # 0 − (−0) = +0
    return out


#: float64 elements per row block of the expansion path on CPU (2 MiB)
CHUNK_ELEMENTS = 1 << 18


def _chunk_rows(width: int) -> int:
    """Rows per block of the CPU expansion path: a multiple of 64 with about :data:`CHUNK_ELEMENTS` elements.

    Why blocks: a [N, P] float64 temporary of the whole problem (200 MB for the joint fit's 25,000 × 1,000) is a
    fresh mmap of the C allocator every time, and its page faults cost more than the arithmetic (measured on
    this project's 2-core VM: 2.2-3.3x less thread CPU time for ``local_scatter_neighbours`` with 128-row blocks
    than with 2048-row ones). Whole multiples of 64 rows, because MKL's GEMM gave bit-identical rows for every
    block of 64 rows or more in a test (and not for blocks of 1 or 7), so blocking does not change the result.
    """
    return max(64, (CHUNK_ELEMENTS // max(width, 1)) // 64 * 64)
