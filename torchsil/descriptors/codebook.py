"""Codebook of shape-context centres by k-means (paper §2: "vector quantizing the 60-D shape context space").

Seeded greedy k-means++ initialisation (Arthur & Vassilvitskii 2007, with scikit-learn's local trials), then Lloyd iterations, all in torch on the
data's device and dtype. Sampling (subsampling, k-means++ draws) uses a seeded CPU ``torch.Generator``, so
the result depends only on the data and ``seed``, not on the device.

Empty clusters: after an assignment step, every centre that lost all its points is re-seeded at one of the
points farthest from their own centre (the largest squared distances, one point per empty cluster), which
both removes the empty cluster and splits the worst-fitted region. Convergence as scikit-learn: stop when
the total squared centre shift is at most ``tol`` times the mean per-feature variance of the data.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor
from tqdm.auto import tqdm

from torchsil._checks import check_param, check_shape
from torchsil.descriptors.soft_histogram import squared_distances

__all__ = ["fit_codebook", "assign"]

_ROWS = 16384  # rows per distance block in assignment: [16384, K] temporaries


def assign(x: Tensor, centres: Tensor) -> tuple[Tensor, Tensor]:
    """Nearest centre of every row and its squared distance (in blocks of rows, bounded memory).

    Args:
        x (Tensor[M, D]): data.
        centres (Tensor[K, D]): centres.

    Returns:
        labels (Tensor[M]): int64 index of the nearest centre.
        d2 (Tensor[M]): squared distance to it.
    """
    check_shape(x, "x", ["M", "D"])
    check_shape(centres, "centres", ["K", x.shape[1]])
    labels, dists = [], []
    for s in range(0, x.shape[0], _ROWS):
        d2, lab = squared_distances(x[s:s + _ROWS], centres).min(dim=1)  # [rows]
        labels.append(lab)
        dists.append(d2)
    return torch.cat(labels), torch.cat(dists)


def _kmeans_pp(x: Tensor, k: int, gen: torch.Generator) -> Tensor:
    """Greedy k-means++ seeding (as scikit-learn): each next centre is the best of ``2 + ⌊ln k⌋`` candidates
    drawn with probability ∝ squared distance to the nearest chosen centre (the one that lowers the total
    squared distance most). Plain k-means++ (one candidate) more often puts two centres in one cluster."""
    M = x.shape[0]
    trials = 2 + int(math.log(k))
    first = int(torch.randint(M, (1,), generator=gen))
    chosen = [first]
    d2 = squared_distances(x, x[first:first + 1])[:, 0]  # [M]
    for _ in range(1, k):
        p = d2.double().cpu()
        if float(p.sum()) > 0:
            cand = torch.multinomial(p / p.sum(), trials, replacement=True, generator=gen)  # [T]
        else:  # every point coincides with a chosen centre: draw uniformly
            cand = torch.randint(M, (trials,), generator=gen)
        cand = cand.to(x.device)
        d2c = torch.minimum(d2[:, None], squared_distances(x, x[cand]))  # [M, T]
        best = int(d2c.sum(0).argmin())
        chosen.append(int(cand[best]))
        d2 = d2c[:, best]
    return x[torch.tensor(chosen, device=x.device)]


def _lloyd(x: Tensor, centres: Tensor, max_iter: int, tol_abs: float, progress: bool, desc: str
           ) -> tuple[Tensor, dict]:
    K = centres.shape[0]
    n_reseeded, converged, it = 0, False, 0
    bar = tqdm(range(max_iter), desc=desc, disable=not progress, leave=False)
    for it in bar:
        labels, d2 = assign(x, centres)
        counts = torch.bincount(labels, minlength=K)  # [K]
        sums = torch.zeros_like(centres).index_add_(0, labels, x)  # [K, D]
        new = sums / counts.clamp(min=1)[:, None].to(x.dtype)
        empty = (counts == 0).nonzero().flatten()
        if empty.numel():
            far = torch.topk(d2, empty.numel()).indices  # the worst-fitted points, one per empty cluster
            new[empty] = x[far]
            n_reseeded += int(empty.numel())
        shift = float(((new - centres) ** 2).sum())
        centres = new
        bar.set_postfix(shift=f"{shift:.3g}")
        if shift <= tol_abs and not empty.numel():
            converged = True
            break
    labels, d2 = assign(x, centres)
    counts = torch.bincount(labels, minlength=K)
    return centres, {"inertia": float(d2.sum()), "n_iter": it + 1, "converged": converged,
                     "n_reseeded": n_reseeded, "counts": counts, "n_empty": int((counts == 0).sum())}


def fit_codebook(shape_contexts: Tensor, k: int = 100, *, seed: int = 0, max_iter: int = 100, tol: float = 1e-4,
                 n_init: int = 1, max_samples: int | None = 100_000, init: Tensor | None = None,
                 progress: bool = False) -> tuple[Tensor, dict]:
    """k-means codebook of shape contexts (paper §2: 100 centres in the 60-D shape-context space).

    Args:
        shape_contexts (Tensor[M, D]): training vectors (rows of valid points only).
        k: number of centres K.
        seed: seeds the CPU generator behind subsampling and k-means++.
        max_iter: most Lloyd iterations per run.
        tol: convergence threshold on the total squared centre shift, relative to the mean feature variance.
        n_init: independent k-means++ runs; the one with the lowest inertia is kept.
        max_samples: fit on a random subset of this many rows when there are more (None: all rows).
        init (Tensor[K, D] | None): start from these centres instead of k-means++ (then ``n_init`` must be 1).
        progress: show a tqdm bar over the iterations.

    Returns:
        centres (Tensor[K, D]): in the data's dtype and device.
        info (dict): ``inertia`` (sum of squared distances to the nearest centre, over the rows used),
        ``n_iter``, ``converged``, ``n_reseeded`` (empty clusters re-seeded), ``counts`` (Tensor[K] cluster
        sizes), ``n_empty`` (0 unless there are fewer distinct rows than K), ``n_samples``, ``runs``
        (inertia of each run).

    Shape:
        ``[M, D]`` → ``[K, D]``.

    Example:
        >>> x = torch.cat([torch.zeros(5, 2), torch.ones(5, 2)])
        >>> c, info = fit_codebook(x, 2)
        >>> sorted(c[:, 0].tolist()), info["inertia"]
        ([0.0, 1.0], 0.0)
    """
    check_shape(shape_contexts, "shape_contexts", ["M", "D"])
    if not shape_contexts.is_floating_point():
        raise TypeError(f"'shape_contexts' must be a floating-point tensor, got {shape_contexts.dtype} instead")
    M, D = shape_contexts.shape
    check_param("k", k, kind=int, low=1, high=M)
    check_param("seed", seed, kind=int)
    check_param("max_iter", max_iter, kind=int, low=1)
    check_param("tol", tol, kind=(int, float), low=0.0)
    check_param("n_init", n_init, kind=int, low=1)
    if max_samples is not None:
        check_param("max_samples", max_samples, kind=int, low=k)
    if init is not None:
        check_shape(init, "init", [k, D])
        if n_init != 1:
            raise ValueError(f"The 'n_init' parameter must be 1 when 'init' is given, got {n_init} instead")
    if not bool(torch.isfinite(shape_contexts).all()):
        raise ValueError("'shape_contexts' must be finite, got NaN or inf entries")
    gen = torch.Generator().manual_seed(seed)
    x = shape_contexts
    if max_samples is not None and M > max_samples:
        pick = torch.randperm(M, generator=gen)[:max_samples].sort().values.to(x.device)
        x = x[pick]
    tol_abs = float(tol) * float(x.var(dim=0, unbiased=False).mean())
    best, best_info, runs = None, None, []
    for run in range(n_init):
        start = init.to(x) if init is not None else _kmeans_pp(x, k, gen)
        centres, info = _lloyd(x, start, max_iter, tol_abs, progress, f"k-means {run + 1}/{n_init}")
        runs.append(info["inertia"])
        if best_info is None or info["inertia"] < best_info["inertia"]:
            best, best_info = centres, info
    best_info.update(n_samples=x.shape[0], runs=runs)
    return best, best_info
