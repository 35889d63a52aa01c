"""Local shape contexts on silhouette outline points (paper §2; Belongie et al. 2002, log-polar bins).

At every outline point i, a 5 radial × 12 angular log-polar histogram of the *other* outline points j
within a small region "roughly the size of a limb", normalised only by the number of points in that region.

Bins (all radii are fractions of the silhouette's height h = max v − min v over its valid points, so the
histograms are translation and scale invariant):

- Radial: edges ``e_0 < e_1 < … < e_{R-1}`` spaced evenly in log from ``r_inner·h`` to ``r_outer·h``
  (:func:`radial_edges`). Bin 0 is ``[0, e_0)``, bin r is ``[e_{r-1}, e_r)``; points at distance ≥ ``e_{R-1}``
  are outside the region and not counted (Belongie's convention: the innermost bin also holds everything
  closer than ``r_inner``).
- Angular: the angle of j − i measured counter-clockwise from image-right with **image-up as up** (not
  rotation invariant: people are upright). With w = 2π/A, bin a covers ``[(a − ¼)·w, (a + ¾)·w)``. The
  quarter-bin offset keeps every common pixel-grid direction (0°, 45°, 90°, slopes 1:2 and 1:3) at least
  3.8° from a bin edge, so float32, float64 and ONNX Runtime put the points of real outlines (long
  straight, diagonal and staircase runs) in the same bins; with edges at 0° or 45° they would not.
- Flat index ``r·A + a``; each histogram is divided by the number of points in its region (a point whose
  region is empty gets an all-zero histogram); the point itself is not counted; padding points
  (``valid`` False) neither vote nor get histograms (their rows are zero). A silhouette of height 0 has no
  regions: all its histograms are zero.

Region size. ``r_outer = 0.25`` of the height: the length of a thigh or a shank (0.245 h and 0.246 h in
Drillis & Contini's segment table, Winter, *Biomechanics and Motor Control of Human Movement*, table 4.1),
i.e. "roughly the size of a limb". ``r_inner = 0.02``: for a 110 px tall person the edges are 2.2, 4.1, 7.8,
14.6 and 27.5 px, so the innermost bin sees the outline's own tangent (two neighbours either side at the
~1 px spacing of 400 points), the middle ones the far side of a limb (limb widths are 0.06-0.1 h) and the
outer ring the neighbouring limb.

Rounding. float32 atan2 and log differ by an ulp between torch on CPU, CUDA and ONNX Runtime, so a pair lying
within that of a bin edge can land in the neighbouring bin (measured on stick-figure outlines: about one
histogram row in 2000 differs between torch and ONNX Runtime, by one pair; z then moves by ~1e-4). The
quarter-bin offset keeps that rare: without it, every diagonal outline run sat on an edge.

Speed. All pairs (i, j) are evaluated (``B·N²``), in blocks of about 40 000 pairs so that the temporaries stay
in cache, with in-place arithmetic and one ``scatter_add`` per block; the same code without blocks is what
``torch.onnx.export`` traces.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from torchsil._checks import check_param, check_shape

__all__ = ["shape_context", "ShapeContext", "radial_edges", "silhouette_height", "check_sizes",
           "N_RADIAL", "N_ANGULAR", "R_INNER", "R_OUTER"]

N_RADIAL = 5  # paper: 5 radial bins
N_ANGULAR = 12  # paper: 12 angular bins
R_OUTER = 0.25  # region radius / silhouette height: about a thigh or shank length (see module docstring)
R_INNER = 0.02  # innermost radial edge / silhouette height: about 2 px on a 110 px person (span 12.5:1)
ANGULAR_OFFSET = 0.25  # bin a covers [(a − ¼)·w, (a + ¾)·w): no pixel-grid direction sits on a bin edge
DEFAULT_BLOCK = 40_000  # pairs per block in eager mode: 160 kB float32 temporaries, measured fastest


def radial_edges(n_radial: int, r_inner: float, r_outer: float) -> list[float]:
    """The radial bin edges as fractions of the silhouette height: ``n_radial`` values, log-spaced.

    The last edge is exactly ``r_outer``; with ``n_radial = 1`` the only edge is ``r_outer``.

    Example:
        >>> radial_edges(3, 0.25, 1.0)
        [0.25, 0.5, 1.0]
    """
    if n_radial == 1:
        return [float(r_outer)]
    ratio = r_outer / r_inner
    edges = [r_inner * ratio ** (k / (n_radial - 1)) for k in range(n_radial - 1)]
    return [float(e) for e in edges] + [float(r_outer)]


def silhouette_height(points: Tensor, valid: Tensor) -> Tensor:
    """Height of each silhouette: max v − min v over its valid points (0 when it has none).

    Args:
        points (Tensor[B, N, 2]): ``(u, v)`` pixel coordinates.
        valid (Tensor[B, N]): bool, False for padding.

    Returns:
        Tensor[B]: heights in pixels, in the points' dtype.
    """
    v = points[..., 1]  # [B, N]
    inf = torch.full_like(v, math.inf)
    top = torch.where(valid, v, inf).amin(dim=1)  # [B]
    bottom = torch.where(valid, v, -inf).amax(dim=1)  # [B]
    return torch.where(valid.any(dim=1), bottom - top, torch.zeros_like(top))


def check_sizes(x: Tensor, name: str, spec: list, sizes, like: str) -> None:
    """``check_shape(x, name, spec)``, then that ``x.shape`` equals ``sizes`` (the shape of argument ``like``).

    ``check_shape`` takes sizes from another tensor as ints, which fails on the symbolic sizes that
    ``torch.export`` traces with; this compares them instead.
    """
    check_shape(x, name, spec)
    if any(a != b for a, b in zip(x.shape, sizes)):
        raise ValueError(f"'{name}' must have shape {list(sizes)} to match '{like}', got {list(x.shape)} instead")


def _check_settings(n_radial, n_angular, r_inner, r_outer) -> None:
    check_param("n_radial", n_radial, kind=int, low=1)
    check_param("n_angular", n_angular, kind=int, low=1)
    check_param("r_outer", r_outer, kind=(int, float), low=0.0, low_open=True)
    check_param("r_inner", r_inner, kind=(int, float), low=0.0, high=r_outer, low_open=True, high_open=True)


def _radial_constants(h: Tensor, n_radial: int, r_inner: float, r_outer: float) -> tuple[Tensor, float]:
    """``log(e_0²)`` per silhouette and the factor ``c_r`` that maps ``log(d²) − log(e_0²)`` to radial bins."""
    edges = radial_edges(n_radial, r_inner, r_outer)
    e0 = h * edges[0]  # [B]
    c_r = (n_radial - 1) / math.log((r_outer / r_inner) ** 2) if n_radial > 1 else 1.0
    return torch.log(e0 * e0), c_r


def _angular_bin(dx: Tensor, dy: Tensor, n_angular: int) -> Tensor:
    """Unwrapped angular bin in [0, A] (A means bin 0) of the vectors (−dx, dy); in place on a fresh atan2."""
    return torch.atan2(dy, dx).add_(math.pi).mul_(n_angular / (2.0 * math.pi)).add_(ANGULAR_OFFSET).floor_()


def _pair_bins(u: Tensor, v: Tensor, ui: Tensor, vi: Tensor, pen: Tensor, loge0: Tensor, c_r: float,
               n_radial: int, n_angular: int) -> Tensor:
    """Flat bin index of every (row i, column j) pair: ``r·(A+1) + a``, r = R for pairs outside the region.

    Shapes: u, v, pen ``[B, N]`` (columns j); ui, vi ``[B, r]`` (rows i); loge0 ``[B]`` → ``[B, r, N]`` int64.
    """
    dx = ui[:, :, None] - u[:, None, :]  # [B, r, N]  u_i − u_j  (the vector j − i, negated)
    dy = v[:, None, :] - vi[:, :, None]  # [B, r, N]  v_j − v_i  (= −(up component of j − i))
    a = _angular_bin(dx, dy, n_angular)  # [B, r, N] in [0, A]
    d2 = dx.mul_(dx).addcmul_(dy, dy).add_(pen[:, None, :])  # [B, r, N] squared distance (+inf: no vote)
    rb = d2.log_().sub_(loge0[:, None, None]).mul_(c_r).floor_().add_(1.0).clamp_(0.0, float(n_radial))
    return rb.mul_(n_angular + 1).add_(a).long()  # [B, r, N]


def _shape_context_all(points: Tensor, valid: Tensor, n_radial: int, n_angular: int, r_inner: float,
                       r_outer: float, block: int | None) -> Tensor:
    """Shape contexts of a batch, at most ``block`` pairs (i, j) at a time (all at once for None)."""
    B, N, _ = points.shape
    R, A = n_radial, n_angular
    width = (R + 1) * (A + 1)  # per row: R rings + 1 ring "outside"; A angular columns + 1 that wraps to 0
    h = silhouette_height(points, valid)  # [B]
    loge0, c_r = _radial_constants(h, R, r_inner, r_outer)
    votes = valid & (h > 0)[:, None]  # [B, N] points that vote (a flat silhouette has no regions)
    zero = torch.zeros((), dtype=points.dtype, device=points.device)
    pen = torch.where(votes, zero, zero + math.inf)  # [B, N] added to d²: +inf sends a pair outside
    u, v = points[..., 0], points[..., 1]  # [B, N]
    if block is None:
        bins = _pair_bins(u, v, u, v, pen, loge0, c_r, R, A)  # [B, N, N]
        hist = torch.zeros(B, N, width, dtype=points.dtype, device=points.device)
        hist = hist.scatter_add(2, bins, torch.ones_like(bins, dtype=points.dtype))  # [B, N, width]
        return _normalise(hist, votes, valid, R, A)
    # blocks small enough to stay in cache: several silhouettes, or a run of rows of one silhouette; the
    # counts of one group of silhouettes are finished before the next group starts (small temporaries)
    sils = max(1, block // (N * N))
    rows = N if sils > 1 else max(1, min(N, block // N))
    ones = torch.ones(min(sils, B), rows, N, dtype=points.dtype, device=points.device)
    out = torch.empty(B, N, R * A, dtype=points.dtype, device=points.device)
    for b0 in range(0, B, sils):
        b1 = min(b0 + sils, B)
        ub, vb, pb, lb = u[b0:b1], v[b0:b1], pen[b0:b1], loge0[b0:b1]
        hist = torch.zeros(b1 - b0, N, width, dtype=points.dtype, device=points.device)
        for s in range(0, N, rows):
            e = min(s + rows, N)
            bins = _pair_bins(ub, vb, ub[:, s:e], vb[:, s:e], pb, lb, c_r, R, A)  # [b, e − s, N]
            hist[:, s:e].scatter_add_(2, bins, ones[:b1 - b0, :e - s])
        out[b0:b1] = _normalise(hist, votes[b0:b1], valid[b0:b1], R, A)
    return out


def _normalise(hist: Tensor, votes: Tensor, valid: Tensor, R: int, A: int) -> Tensor:
    """Counts ``[b, N, (R+1)·(A+1)]`` → histograms ``[b, N, R·A]``: wrap, drop self and outside, normalise."""
    b, N, _ = hist.shape
    h4 = hist.view(b, N, R + 1, A + 1)  # in place on the counts
    h4[..., 0] += h4[..., A]  # angular column A is angle 2π − ¼ bin ... 2π: bin 0
    # each voting point also met itself (distance 0, which bins as radial 0, angular A // 2): take it out
    h4[:, :, 0, A // 2] -= votes.to(hist.dtype)
    counts = h4[:, :, :R, :A]  # [b, N, R, A] view without the "outside" ring and the wrap column
    scale = valid.to(hist.dtype) / counts.sum(dim=(2, 3)).clamp(min=1.0)  # [b, N] 1 / points in region
    return (counts * scale[:, :, None, None]).reshape(b, N, R * A)


def shape_context(points: Tensor, valid: Tensor | None = None, *, n_radial: int = N_RADIAL,
                  n_angular: int = N_ANGULAR, r_inner: float = R_INNER, r_outer: float = R_OUTER,
                  block: int | None = DEFAULT_BLOCK) -> Tensor:
    """Log-polar local shape context at every outline point (paper §2; bins as in the module docstring).

    Exact binning rule (the test's loop reference follows it operation for operation): for i ≠ j, both
    valid, with ``dx = u_i − u_j``, ``dy = v_j − v_i`` and ``d² = dx² + dy²``,

    - radial ``r = clamp(floor((log d² − log e_0²) · c_r) + 1, 0, R)`` with ``c_r = (R − 1) / log((r_outer /
      r_inner)²)`` (this is bin r of :func:`radial_edges`; r = R means outside the region),
    - angular ``a = floor((atan2(dy, dx) + π) · A / 2π + ¼) mod A`` (atan2 of the negated vector plus π is the
      angle of j − i in [0, 2π], counter-clockwise from image-right with image-up as up).

    Args:
        points (Tensor[B, N, 2]): outline points ``(u, v)`` in pixels, float.
        valid (Tensor[B, N] | None): bool, False for padding points; None means all valid.
        n_radial: radial bins R.
        n_angular: angular bins A.
        r_inner: innermost radial edge, as a fraction of the silhouette height.
        r_outer: region radius, as a fraction of the silhouette height.
        block: most pairs (i, j) evaluated at once (several silhouettes, or runs of rows of one); small blocks
            stay in cache. None evaluates all ``B·N²`` pairs in one go (used while exporting).

    Returns:
        Tensor[B, N, R·A]: histograms (flat index ``r·A + a``), each summing to 1, or all zero for a point whose
        region holds no other point and for padding points.

    Shape:
        ``[B, N, 2]``, ``[B, N]`` → ``[B, N, R·A]``.

    Example:
        >>> pts = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 8.0]]])
        >>> sc = shape_context(pts)
        >>> sc.shape, sc[0, 0].nonzero().flatten().tolist()
        (torch.Size([1, 4, 60]), [36, 39])
    """
    check_shape(points, "points", ["B", "N", 2])
    if not points.is_floating_point():
        raise TypeError(f"'points' must be a floating-point tensor, got {points.dtype} instead")
    if valid is None:
        valid = torch.ones(points.shape[:2], dtype=torch.bool, device=points.device)
    check_sizes(valid, "valid", ["B", "N"], points.shape[:2], "points")
    if valid.dtype != torch.bool:
        raise TypeError(f"'valid' must be a bool tensor, got {valid.dtype} instead")
    _check_settings(n_radial, n_angular, r_inner, r_outer)
    if block is not None:
        check_param("block", block, kind=int, low=1)
    if torch.compiler.is_exporting():
        block = None
    return _shape_context_all(points, valid, n_radial, n_angular, float(r_inner), float(r_outer), block)


class ShapeContext(nn.Module):
    """Module shell around :func:`shape_context`: stores the bin settings; ``forward`` calls the function.

    Args:
        n_radial, n_angular, r_inner, r_outer, block: as :func:`shape_context`.

    Shape:
        ``forward(points [B, N, 2], valid [B, N] | None) → [B, N, R·A]``.
    """

    def __init__(self, n_radial: int = N_RADIAL, n_angular: int = N_ANGULAR, r_inner: float = R_INNER,
                 r_outer: float = R_OUTER, block: int | None = DEFAULT_BLOCK) -> None:
        super().__init__()
        _check_settings(n_radial, n_angular, r_inner, r_outer)
        if block is not None:
            check_param("block", block, kind=int, low=1)
        self.n_radial, self.n_angular = n_radial, n_angular
        self.r_inner, self.r_outer = float(r_inner), float(r_outer)
        self.block = block

    @property
    def n_bins(self) -> int:
        """Length of one histogram, R·A."""
        return self.n_radial * self.n_angular

    def forward(self, points: Tensor, valid: Tensor | None = None) -> Tensor:
        return shape_context(points, valid, n_radial=self.n_radial, n_angular=self.n_angular,
                             r_inner=self.r_inner, r_outer=self.r_outer, block=self.block)

    def extra_repr(self) -> str:
        return (f"n_radial={self.n_radial}, n_angular={self.n_angular}, r_inner={self.r_inner:g}, "
                f"r_outer={self.r_outer:g}")
