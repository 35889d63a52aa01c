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

Rounding. The bins are decided by comparisons of rounded products and sums only (squared distance against
squared radii; the angle by a quadrant from signs, then ``q ≥ p·tan β`` against the edges of that quadrant:
:func:`shape_context` gives the exact rule), so torch on CPU and CUDA, the C kernel, the Python loop reference
and ONNX Runtime, which all round float32/float64 products and sums the same way (IEEE, no fused
multiply-add), put every pair in the same bin. Before, bins were ``floor`` of ``log d²`` and of ``atan2``,
whose last-ulp rounding differs between libms (about one histogram row in 2000 differed between torch and ONNX
Runtime, by one pair); the two rules give the same bins except for a pair within a rounding of an edge. The
quarter-bin offset keeps such pairs rare between float32 and float64: without it, every diagonal outline run
sat on an edge.

Speed. On CPU (float32/float64) the counts come from a small C kernel compiled at first use with the system C
compiler and loaded with ctypes (no torch headers, no download; ``kernel_backend()`` says whether it is in use,
``TORCHSIL_SC_KERNEL=torch`` turns it off): the points of a silhouette sorted by v, each pair i < j evaluated
once and counted for both ends (the reverse vector's bin follows exactly), the loop over j stopped at the
first point whose vertical distance alone puts it outside the region; a batch is split over torch's intra-op
thread count (``torch.get_num_threads()``), the silhouettes counted at once (ctypes releases the GIL). Elsewhere
(other devices and dtypes,
export, no compiler) all pairs (i, j) are evaluated in torch ops, in blocks of about 40 000 pairs so that the
temporaries stay in cache, with one ``scatter_add`` per block; the same code without blocks is what
``torch.onnx.export`` traces. ``benchmarks/bench_descriptor.py`` measures both against a naive dense version.
"""
from __future__ import annotations

import ctypes
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor

import torch
from torch import Tensor, nn

from torchsil._checks import check_param, check_shape

__all__ = ["shape_context", "ShapeContext", "radial_edges", "angular_thresholds", "silhouette_height", "check_sizes",
           "kernel_backend",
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


def angular_thresholds(n_angular: int) -> tuple[list[list[float]], list[int], int]:
    """The angular bin edges of the binning rule, per quadrant: ``(tangents, base, first)``.

    The lower edge of bin a is at the angle ``β_a = (a − ¼)·2π/A`` (mod 2π). Quadrant Q covers angles
    ``[Q·π/2, (Q+1)·π/2)``; ``tangents[Q]`` lists ``tan(β − Q·π/2)`` for the edges β in it (ascending) and
    ``base[Q]`` counts the edges in the quadrants before it. ``first`` is the bin whose edge is the smallest
    angle in ``[0, 2π)``; the bin at angle θ is ``(first − 1 + c) mod A`` with c the number of edges ≤ θ.

    Example:
        >>> t, base, first = angular_thresholds(12)
        >>> [round(x, 4) for x in t[0]], base, first
        ([0.4142, 1.3032, 7.5958], [0, 3, 6, 9], 1)
    """
    # edge a at (a − ¼)/A turns = m/(4A) quarter turns with m = (4a − 1) mod 4A, in integers so that edges a
    # quarter turn apart get the very same tangent (the rule then commutes with exact rotations by π/2)
    tangents: list[list[float]] = [[], [], [], []]
    edges = sorted(((4 * a - 1) % (4 * n_angular), a) for a in range(n_angular))
    for m, _ in edges:
        q = m // n_angular
        tangents[q].append(math.tan((m - q * n_angular) / n_angular * (math.pi / 2)))
    base = [sum(len(t) for t in tangents[:q]) for q in range(4)]
    return tangents, base, edges[0][1]


def _self_bin(n_angular: int) -> int:
    """Angular bin of the zero vector under the rule (a point and itself, or coincident points): quadrant 1 with
    every edge of it passed, i.e. the bin just below the angle π (A // 2 with the quarter-bin offset)."""
    tangents, base, first = angular_thresholds(n_angular)
    return (first - 1 + base[1] + len(tangents[1])) % n_angular


def _radial_thresholds(h: Tensor, n_radial: int, r_inner: float, r_outer: float) -> Tensor:
    """Squared radial edges ``T_k = (h·e_k)²`` per silhouette, in the dtype of ``h``: ``[B]`` → ``[B, R]``."""
    edges = torch.tensor(radial_edges(n_radial, r_inner, r_outer), dtype=h.dtype, device=h.device)
    e = h[:, None] * edges[None, :]
    return e * e


def _pair_bins(u: Tensor, v: Tensor, ui: Tensor, vi: Tensor, votes: Tensor, T: Tensor, tq: Tensor, base: Tensor,
               first: int, n_radial: int, n_angular: int) -> Tensor:
    """Flat bin index ``r·A + a`` of every (row i, column j) pair (the rule of :func:`shape_context`); r = R for
    pairs outside the region or with a column that does not vote.

    Shapes: u, v, votes ``[B, N]`` (columns j); ui, vi ``[B, r]`` (rows i); T ``[B, R]``; tq ``[4, K]`` (edge
    tangents per quadrant, padded with +inf); base ``[4]`` long → ``[B, r, N]`` int64.
    """
    X = u[:, None, :] - ui[:, :, None]  # [B, r, N]  u_j − u_i
    Y = vi[:, :, None] - v[:, None, :]  # [B, r, N]  v_i − v_j: image-up component of j − i
    d2 = X * X
    d2 = d2 + Y * Y  # two roundings, no fused multiply-add: the rule's d²
    rb = (d2 >= T[:, 0, None, None]).to(torch.int32)  # [B, r, N] squared edges passed: the ring
    for k in range(1, n_radial):
        rb += d2 >= T[:, k, None, None]
    rb = torch.where(votes[:, None, :], rb, n_radial)
    # the quadrant's reflection / rotation of the rule maps (X, Y) to (|X|, |Y|) or, in quadrants 1 and 3,
    # to (|Y|, |X|); quadrant 1 holds X ≤ 0 < Y and the zero vector, quadrant 3 X ≥ 0 > Y
    lower = (Y < 0) | ((Y == 0) & (X < 0))  # quadrants 2, 3
    odd = ~(((X > 0) & (Y >= 0)) | ((X < 0) & (Y <= 0)))  # quadrants 1, 3
    aX, aY = X.abs(), Y.abs()
    p, q = torch.where(odd, aY, aX), torch.where(odd, aX, aY)  # both ≥ 0; angle in the quadrant atan(q / p)
    tq = tq.to(p.dtype)
    if tq.shape[0] == 1:  # the same edges in every quadrant: base[Q] = Q·K
        K = tq.shape[1]
        c = lower.to(torch.int32) * (2 * K) + odd.to(torch.int32) * K
        for k in range(K):
            c += q >= p * tq[0, k]
    else:
        quad = lower.long() * 2 + odd.long()  # [B, r, N] in 0..3
        c = base[quad]
        for k in range(tq.shape[1]):
            c = c + (q >= p * tq[quad, k])
    a = c + (first - 1)  # in [first − 1, A + first − 1]: one wrap at most (cheaper than a remainder)
    a = torch.where(a >= n_angular, a - n_angular, a)
    if first == 0:
        a = torch.where(a < 0, a + n_angular, a)
    return (rb * n_angular + a).long()  # [B, r, N]


def _angular_tables(n_angular: int, device) -> tuple[Tensor, Tensor, int]:
    tangents, base, first = angular_thresholds(n_angular)
    K = max(len(t) for t in tangents)
    if all(t == tangents[0] for t in tangents):  # A divisible by 4: the same edges in every quadrant
        tq = torch.tensor([tangents[0]], dtype=torch.float64, device=device).reshape(1, K)
    else:
        tq = torch.tensor([t + [math.inf] * (K - len(t)) for t in tangents], dtype=torch.float64, device=device)
    return tq, torch.tensor(base, dtype=torch.long, device=device), first


def _shape_context_torch(points: Tensor, valid: Tensor, h: Tensor, T: Tensor, votes: Tensor, n_radial: int,
                         n_angular: int, block: int | None) -> Tensor:
    """Counts ``[B, N, R·A]`` (points' dtype) in torch ops, at most ``block`` pairs at a time (None: all)."""
    B, N, _ = points.shape
    R, A = n_radial, n_angular
    width = (R + 1) * A  # per row: R rings + 1 ring "outside"
    tq, base, first = _angular_tables(A, points.device)
    u, v = points[..., 0], points[..., 1]  # [B, N]
    if block is None:
        bins = _pair_bins(u, v, u, v, votes, T, tq, base, first, R, A)  # [B, N, N]
        hist = torch.zeros(B, N, width, dtype=points.dtype, device=points.device)
        hist = hist.scatter_add(2, bins, torch.ones_like(bins, dtype=points.dtype))  # [B, N, width]
        return _drop_self(hist, votes, R, A)
    sils = max(1, block // (N * N))
    rows = N if sils > 1 else max(1, min(N, block // N))
    ones = torch.ones(min(sils, B), rows, N, dtype=points.dtype, device=points.device)
    out = torch.empty(B, N, R * A, dtype=points.dtype, device=points.device)
    for b0 in range(0, B, sils):
        b1 = min(b0 + sils, B)
        ub, vb, wb, Tb = u[b0:b1], v[b0:b1], votes[b0:b1], T[b0:b1]
        hist = torch.zeros(b1 - b0, N, width, dtype=points.dtype, device=points.device)
        for s in range(0, N, rows):
            e = min(s + rows, N)
            bins = _pair_bins(ub, vb, ub[:, s:e], vb[:, s:e], wb, Tb, tq, base, first, R, A)  # [b, e − s, N]
            hist[:, s:e].scatter_add_(2, bins, ones[:b1 - b0, :e - s])
        out[b0:b1] = _drop_self(hist, votes[b0:b1], R, A)
    return out


def _drop_self(hist: Tensor, votes: Tensor, R: int, A: int) -> Tensor:
    """Counts ``[b, N, (R+1)·A]`` with self pairs → ``[b, N, R·A]``: drop the outside ring and the self votes."""
    b, N, _ = hist.shape
    h3 = hist.view(b, N, R + 1, A)
    # each voting point also met itself (the zero vector: radial 0, angular _self_bin): take it out
    h3[:, :, 0, _self_bin(A)] -= votes.to(hist.dtype)
    return h3[:, :, :R].reshape(b, N, R * A)


def _normalise(counts: Tensor, valid: Tensor) -> Tensor:
    """Counts ``[b, N, R·A]`` → histograms: each row divided by the points in its region; padding rows zero."""
    scale = valid.to(counts.dtype) / counts.sum(dim=2).clamp(min=1.0)  # [b, N] 1 / points in region
    return counts * scale[:, :, None]


_C_SOURCE = r"""
#include <stdint.h>
/* Shape-context counts: the binning rule of torchsil.descriptors.shape_context, pairs (i, j) and (j, i) at once.
   Points come sorted by v (order[] maps back to their rows), so the j loop stops at the first j with
   (v_i - v_j)^2 >= the outer squared edge: every later pair has d^2 >= that too (rounding is monotone).
   Built with -ffp-contract=off: every product and sum is rounded on its own, as in torch and in Python. */
/* RR, KK: the ring and tangent counts when known at compile time (the default 5 x 12 bins), else the
   run-time R, K. A pair outside the region (or with a column that does not vote) is counted in ring R, which
   the caller drops: no unpredictable branch in the inner loop. */
#define SC_BODY(REAL, RR, KK)                                                                                  \
    for (int64_t b = 0; b < B; ++b) {                                                                          \
        const REAL *P = pts + b * N * 2, *Tb = T + b * R;                                                      \
        const uint8_t *w = votes + b * N;                                                                      \
        const int64_t *o = order + b * N;                                                                      \
        int32_t *O = out + b * N * (R + 1) * A;                                                                \
        const REAL t_out = Tb[R - 1];                                                                          \
        for (int64_t i = 0; i < N; ++i) {                                                                      \
            if (!w[i]) continue;                                                                               \
            const REAL ui = P[2 * i], vi = P[2 * i + 1];                                                       \
            int32_t *Oi = O + o[i] * (R + 1) * A;                                                              \
            for (int64_t j = i + 1; j < N; ++j) {                                                              \
                const REAL Y = vi - P[2 * j + 1];                                                              \
                const REAL y2 = Y * Y;                                                                         \
                if (!(y2 < t_out)) break;                                                                      \
                const REAL X = P[2 * j] - ui;                                                                  \
                const REAL x2 = X * X;                                                                         \
                const REAL d2 = x2 + y2;                                                                       \
                int64_t r = 0;                                                                                 \
                for (int64_t k = 0; k < (RR); ++k) r += d2 >= Tb[k];                                           \
                r = w[j] ? r : R;                                                                              \
                const int lower = (Y < 0) | ((Y == 0) & (X < 0));                                              \
                const REAL Xp = lower ? -X : X, Yp = lower ? -Y : Y;                                           \
                const int odd = Xp <= 0;                                                                       \
                const REAL p = odd ? Yp : Xp, q = odd ? -Xp : Yp;                                              \
                const int64_t q_ij = 2 * lower + odd, q_ji = 2 * (1 - lower) + odd;                            \
                int64_t c_ij = base[q_ij], c_ji = base[q_ji];                                                  \
                if (nq == 1) {                                                                                 \
                    int64_t c = 0;                                                                             \
                    for (int64_t k = 0; k < (KK); ++k) { const REAL pt = p * tq[k]; c += q >= pt; }            \
                    c_ij += c; c_ji += c;                                                                      \
                } else {                                                                                       \
                    for (int64_t k = 0; k < (KK); ++k) {                                                       \
                        const REAL pt_ij = p * tq[q_ij * K + k], pt_ji = p * tq[q_ji * K + k];                 \
                        c_ij += q >= pt_ij; c_ji += q >= pt_ji;                                                \
                    }                                                                                          \
                }                                                                                              \
                int64_t a_ij = first - 1 + c_ij, a_ji = first - 1 + c_ji;                                      \
                a_ij += (a_ij < 0) * A; a_ij -= (a_ij >= A) * A;  /* c in [0, A]: one wrap at most */         \
                a_ji += (a_ji < 0) * A; a_ji -= (a_ji >= A) * A;                                               \
                const int zero = (X == 0) & (Y == 0);  /* coincident points */                                 \
                a_ij = zero ? self_bin : a_ij; a_ji = zero ? self_bin : a_ji;                                  \
                Oi[r * A + a_ij] += 1;                                                                         \
                O[(o[j] * (R + 1) + r) * A + a_ji] += 1;                                                       \
            }                                                                                                  \
        }                                                                                                      \
    }

#define SC_KERNEL(NAME, REAL)                                                                                  \
void NAME(const REAL *pts, const uint8_t *votes, const int64_t *order, const REAL *T, const REAL *tq,         \
          const int64_t *base, int64_t B, int64_t N, int64_t R, int64_t A, int64_t K, int64_t nq,             \
          int64_t first, int64_t self_bin, int32_t *out) {                                                     \
    if (R == 5 && K == 3 && nq == 1) { SC_BODY(REAL, 5, 3) }                                                   \
    else { SC_BODY(REAL, R, K) }                                                                               \
}
SC_KERNEL(sc_counts_f32, float)
SC_KERNEL(sc_counts_f64, double)
"""


class _CKernel:
    """The C counting kernel, compiled with the system C compiler at first use and loaded with ctypes.

    No torch headers, no ninja, no download: one C file, ``cc -O3 -shared -fPIC -ffp-contract=off``, cached
    under ``$TORCHSIL_CACHE`` (default ``~/.cache/torchsil``, else the temp folder) by a hash of the source.
    Where there is no compiler or the build fails, :func:`shape_context` uses its torch ops instead (same
    results). ``TORCHSIL_SC_KERNEL=torch`` turns the kernel off.
    """

    def __init__(self) -> None:
        self._lib = None
        self._error: str | None = None
        self._tried = False
        self._lock = threading.Lock()

    def _build(self) -> None:
        if os.environ.get("TORCHSIL_SC_KERNEL", "").lower() == "torch":
            self._error = "turned off by TORCHSIL_SC_KERNEL=torch"
            return
        cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
        if cc is None:
            self._error = "no C compiler (cc, gcc or clang) on PATH"
            return
        tag = hashlib.sha1((_C_SOURCE + cc).encode()).hexdigest()[:16]
        folders = [os.environ.get("TORCHSIL_CACHE"), os.path.join(os.path.expanduser("~"), ".cache", "torchsil"),
                   os.path.join(tempfile.gettempdir(), f"torchsil-{os.getuid() if hasattr(os, 'getuid') else 0}")]
        errors = []
        for folder in [f for f in folders if f]:
            lib = os.path.join(folder, f"shape_context_{tag}.so")
            try:
                if not os.path.exists(lib):
                    os.makedirs(folder, exist_ok=True)
                    with tempfile.TemporaryDirectory(dir=folder) as tmp:
                        src, so = os.path.join(tmp, "sc.c"), os.path.join(tmp, "sc.so")
                        with open(src, "w") as f:
                            f.write(_C_SOURCE)
                        subprocess.run([cc, "-O3", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math",
                                        "-o", so, src], check=True, capture_output=True, timeout=120)
                        os.replace(so, lib)  # atomic: a concurrent build leaves one complete file
                self._lib = ctypes.CDLL(lib)
                for name in ("sc_counts_f32", "sc_counts_f64"):
                    fn = getattr(self._lib, name)
                    fn.restype = None
                    fn.argtypes = [ctypes.c_void_p] * 6 + [ctypes.c_int64] * 8 + [ctypes.c_void_p]
                return
            except (OSError, subprocess.SubprocessError) as e:
                errors.append(f"{folder}: {type(e).__name__}: {e}")
        self._error = "; ".join(errors)

    def available(self) -> bool:
        with self._lock:
            if not self._tried:
                self._tried = True
                self._build()
        return self._lib is not None

    def why_not(self, points: Tensor) -> str:
        if points.device.type != "cpu" or points.dtype not in (torch.float32, torch.float64):
            return f"it takes float32/float64 CPU tensors, got {points.dtype} on {points.device}"
        if _tracing():
            return "not while tracing or exporting"
        return self._error or "unknown"

    def usable(self, points: Tensor) -> bool:
        return (points.device.type == "cpu" and points.dtype in (torch.float32, torch.float64) and not _tracing()
                and self.available())

    def counts(self, points: Tensor, votes: Tensor, T: Tensor, n_radial: int, n_angular: int) -> Tensor:
        """Counts ``[B, N, R·A]`` int32 of the pairs (i ≠ j) of the rule."""
        if not self.usable(points):
            raise RuntimeError("the C shape-context kernel is not available here: " + self.why_not(points))
        B, N, _ = points.shape
        tq, base, first = _angular_tables(n_angular, "cpu")
        real = points.dtype
        order = points[..., 1].detach().argsort(dim=1)  # [B, N] rows by v: the j loop stops early
        pts = points.detach().gather(1, order[..., None].expand(B, N, 2)).contiguous()
        w = votes.gather(1, order).contiguous().view(torch.uint8)
        Tc = T.detach().to(real).contiguous()
        tqc = tq.to(real).contiguous()
        out = torch.zeros(B, N, (n_radial + 1) * n_angular, dtype=torch.int32)  # ring R: outside, dropped
        fn = self._lib.sc_counts_f32 if real == torch.float32 else self._lib.sc_counts_f64

        def run(b0: int, b1: int) -> None:  # silhouettes [b0, b1): rows of contiguous [B, ...] tensors
            fn(pts[b0].data_ptr(), w[b0].data_ptr(), order[b0].data_ptr(), Tc[b0].data_ptr(), tqc.data_ptr(),
               base.data_ptr(), b1 - b0, N, n_radial, n_angular, tq.shape[1], tq.shape[0], first,
               _self_bin(n_angular), out[b0].data_ptr())

        # ctypes releases the GIL during the call, so torch's intra-op thread count of silhouettes run at once
        # (each silhouette is counted alone: the split cannot change a count)
        workers = min(torch.get_num_threads(), B // _MIN_SILHOUETTES_PER_THREAD)
        if workers <= 1:
            run(0, B)
        else:
            cuts = [round(B * i / workers) for i in range(workers + 1)]
            with ThreadPoolExecutor(max_workers=workers) as pool:
                list(pool.map(run, cuts[:-1], cuts[1:]))
        return out[..., :n_radial * n_angular]


_MIN_SILHOUETTES_PER_THREAD = 8  # below this a thread's start costs more than its share of the counting


def _tracing() -> bool:
    return bool(torch.compiler.is_compiling() or torch.compiler.is_exporting() or torch.jit.is_tracing()
                or torch.jit.is_scripting())


_kernel = _CKernel()


def kernel_backend() -> str:
    """``"c"`` when the compiled counting kernel is in use on CPU, else ``"torch"`` (builds it on first call)."""
    return "c" if _kernel.available() else "torch"


def _shape_context_all(points: Tensor, valid: Tensor, n_radial: int, n_angular: int, r_inner: float,
                       r_outer: float, block: int | None, backend: str) -> Tensor:
    """Shape contexts of a batch: counts by the C kernel or in torch ops, then normalised."""
    h = silhouette_height(points, valid)  # [B]
    T = _radial_thresholds(h, n_radial, r_inner, r_outer)  # [B, R]
    votes = valid & (h > 0)[:, None]  # [B, N] points that vote (a flat silhouette has no regions)
    counts = None
    if backend != "torch" and _kernel.usable(points):
        counts = _kernel.counts(points, votes, T, n_radial, n_angular)  # [B, N, R·A] int32
        if counts is not None:
            counts = counts.to(points.dtype)
    if counts is None:
        if backend == "c":
            raise RuntimeError("backend='c' was asked for but the C shape-context kernel is not available here: "
                               + _kernel.why_not(points))
        counts = _shape_context_torch(points, valid, h, T, votes, n_radial, n_angular, block)
    return _normalise(counts, valid)


def shape_context(points: Tensor, valid: Tensor | None = None, *, n_radial: int = N_RADIAL,
                  n_angular: int = N_ANGULAR, r_inner: float = R_INNER, r_outer: float = R_OUTER,
                  block: int | None = DEFAULT_BLOCK, backend: str = "auto") -> Tensor:
    """Log-polar local shape context at every outline point (paper §2; bins as in the module docstring).

    Exact binning rule (the test's loop reference follows it operation for operation; every operation is
    one IEEE rounding in the points' dtype, no fused multiply-add, no transcendental function): for i ≠ j,
    both voting, with ``X = u_j − u_i`` and ``Y = v_i − v_j`` (the vector j − i, image-up as up),

    - radial: ``d² = X·X + Y·Y`` (each product rounded, then the sum) against the squared edges
      ``T_k = (h·e_k)²`` of :func:`radial_edges`: ``r = #{k : d² ≥ T_k}``; r = R means outside the region;
    - angular: reflect into the upper half plane, ``(X', Y') = −(X, Y)`` when ``Y < 0`` or (``Y = 0`` and
      ``X < 0``), else ``(X, Y)`` (quadrant offset 2 when reflected); then rotate by −π/2 when ``X' ≤ 0``:
      ``(p, q) = (Y', −X')`` (offset +1), else ``(p, q) = (X', Y')``. With Q the quadrant (0..3),
      ``c = base[Q] + #{k : q ≥ p·t_{Q,k}}`` where ``t_{Q,k}`` are the tangents of the edges in quadrant Q
      (:func:`angular_thresholds`, rounded to the dtype), and the bin is ``a = (first − 1 + c) mod A``.
      This is the edge rule of the module docstring, ``[(a − ¼)·w, (a + ¾)·w)``, evaluated with sign tests:
      no edge lies exactly on a pixel-grid direction (their tangents are irrational), so only a pair within
      a rounding of an edge can go either way, and it goes the same way in every exact implementation.
      Coincident points (X = Y = 0) count in bin ``(0, A // 2)``.

    (Until this rule, radial and angular bins were ``floor`` of ``log d²`` and ``atan2``: the same bins except
    for pairs within an ulp of an edge, where the result depended on the libm's rounding.)

    The counting runs in a small C kernel (compiled at first use with the system C compiler, pairs i < j
    once, no temporaries) for float32/float64 CPU tensors, and in torch ops otherwise (other devices, other
    dtypes, while exporting, ``backend="torch"``, or where no compiler is found); both give the same counts.

    Args:
        points (Tensor[B, N, 2]): outline points ``(u, v)`` in pixels, float.
        valid (Tensor[B, N] | None): bool, False for padding points; None means all valid.
        n_radial: radial bins R.
        n_angular: angular bins A.
        r_inner: innermost radial edge, as a fraction of the silhouette height.
        r_outer: region radius, as a fraction of the silhouette height.
        block: torch ops only: most pairs (i, j) evaluated at once (several silhouettes, or runs of rows of one);
            small blocks stay in cache. None evaluates all ``B·N²`` pairs in one go (used while exporting).
        backend: "auto" (the C kernel where it applies, else torch ops), "torch", or "c" (an error where the
            kernel does not apply).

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
    check_param("backend", backend, choices=("auto", "torch", "c"))
    if torch.compiler.is_exporting():
        block = None
    return _shape_context_all(points, valid, n_radial, n_angular, float(r_inner), float(r_outer), block, backend)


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
