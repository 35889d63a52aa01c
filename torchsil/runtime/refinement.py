"""The offline path's continuous refinement (issue 10), torch-free (numpy only): the Viterbi path of
:mod:`torchsil.runtime.hypotheses` moved off its candidates, on the same posterior cost.

:func:`~torchsil.runtime.hypotheses.viterbi_second_order` minimises the offline cost

    cost(x_0..x_{T-1}) = Σ_t U_t(x_t) + Σ_{t≥2} V(x_{t-2}, x_{t-1}, x_t)

(U_t the KDE unary :func:`~torchsil.runtime.hypotheses.kde_unary`, V the dynamics residual of paper eq. 2) over the
training examples offered per frame, so its poses carry the training set's quantisation. :func:`refine_path` lowers
the same cost (:func:`path_cost`) over continuous poses by majorise-minimise: Jensen's inequality bounds each U_t by
a quadratic at the current poses, around the responsibility-weighted mean μ_t of the frame's candidates, and the
bound plus the exact dynamics term is a linear-Gaussian smoothing problem (the MAP poses of the second-order
dynamics observed through μ_t)::

    min_X Σ_{t free} ½ ||x_t − μ_t||²_{π_x} + Σ_{t≥2} ½ ||x_t − f(x_{t-1}, x_{t-2})||²_{π_d}

Its Hessian is block-pentadiagonal (:func:`smoother_blocks`) and does not change between iterations, so it is
factorised once (:class:`_SmootherFactor`, a block-banded Cholesky factor with held frames) and each iteration is two
banded triangular solves. The cost never rises (tests check it, and the banded solve against a dense one, in
``tests/runtime/test_refinement.py``).
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from torchsil.runtime.checks import as_array, check_int
from torchsil.runtime.hypotheses import HypothesisTables, kde_unary

__all__ = ["path_cost", "refine_path", "smoother_blocks", "SmootherBlocks"]


class SmootherBlocks(NamedTuple):
    """The smoother's Hessian H in block form (:func:`smoother_blocks`; H is symmetric, block-pentadiagonal).

    Attributes:
        D: ndarray[T, m, m], the diagonal blocks H[t, t].
        E1: ndarray[T−1, m, m], the blocks H[t+1, t].
        E2: ndarray[T−2, m, m], the blocks H[t+2, t].
    """

    D: np.ndarray
    E1: np.ndarray
    E2: np.ndarray


class _CandidateGroup(NamedTuple):
    """The free frames of :func:`refine_path` that offer the same number K of candidates, stacked."""

    frames: np.ndarray  # [G] frame indices
    x: np.ndarray       # [G, K, m] the candidates
    ez: np.ndarray      # [G, K] their descriptor term ||z_t − z_n||²/(2σ_z²) − log w_n (fixed over the iterations)


_CHUNK = 256  # frames whose candidate temporaries the refinement holds at once


def path_cost(tables: HypothesisTables, z, X, cand_x: Sequence, cand_z: Sequence, free,
              cand_w: Sequence | None = None) -> float:
    """The offline posterior cost Σ_t U_t(x_t) + Σ_{t≥2} V(x_{t-2}, x_{t-1}, x_t) of poses ``X`` [T, m] (any
    poses, not only candidates), with U_t the KDE on frame t's candidates ``cand_x[t]`` / ``cand_z[t]`` (prior
    log-weights ``cand_w[t]``, None: 0) for the ``free`` frames (bool [T]; the others are given and carry no
    unary)."""
    X = np.asarray(X, np.float64)
    u = sum(float(kde_unary(z[t], X[t: t + 1], cand_z[t], cand_x[t], float(tables.var_z), tables.prec_x,
                            None if cand_w is None else cand_w[t])[0])
            for t in np.flatnonzero(free))
    if X.shape[0] < 3:
        return u
    R = tables.predict(X[1:-1], X[:-2]) - X[2:]
    return u + 0.5 * float((R * R * np.asarray(tables.prec_d, np.float64)).sum())


def refine_path(tables: HypothesisTables, z, X0, cand_x: Sequence, cand_z: Sequence, free=None, *,
                iterations: int = 10, heading_circle: bool = True, cand_w: Sequence | None = None) -> np.ndarray:
    """Lower the offline cost further by moving the Viterbi path's poses off the candidates, into the continuous
    pose space between them (a majorise-minimise iteration on the same posterior).

    The path of :func:`~torchsil.runtime.hypotheses.viterbi_second_order` is restricted to the training examples
    offered per frame, so it carries their quantisation. Each iteration bounds the KDE unary U_t by Jensen's
    inequality at the current poses: with the responsibilities w_tn ∝ exp(−||z_t − z_n||²/(2σ_z²) − ½ Σ_i π_x,i
    (x_t,i − x_n,i)²) of frame t's candidates, U_t(x) ≤ ½ Σ_i π_x,i (x_i − μ_t,i)² + const with
    μ_t = Σ_n w_tn x_n (equality at the current pose). Minimising that bound plus the exact dynamics term is a
    linear-Gaussian smoothing problem,

        min_X Σ_{t free} ½ ||x_t − μ_t||²_{π_x} + Σ_{t≥2} ½ ||x_t − f(x_{t-1}, x_{t-2})||²_{π_d},

    solved exactly by a block-banded Cholesky factorisation of its Hessian (:func:`smoother_blocks`, made once:
    only the right-hand side changes between iterations), the given frames held. So the cost never rises (tests
    check it, and the solve against a dense one). Only the heading pair is then put back on its circle (the
    radius of the frame's starting pose), as the regressors' outputs are.

    Args:
        tables: :class:`HypothesisTables` (σ_z², π_x, π_d and the dynamics).
        z: ndarray[T, d]. X0: ndarray[T, m], the starting poses (the Viterbi path).
        cand_x, cand_z: per frame, the candidates ndarray[K_t, m] and their descriptors ndarray[K_t, d] (the KDE's
            support, as :func:`kde_unary`); ignored on frames that are not free.
        free: ndarray[T] bool, the frames to move (default all); the others stay as given (pinned poses).
        iterations: MM iterations (0: X0 unchanged).
        heading_circle: put (x_0, x_1) back on the circle of X0's radius at the end.
        cand_w: optional, per frame the candidates' prior log-weights ndarray[K_t] (as :func:`kde_unary`); None: 0.

    Returns:
        ndarray[T, m] float64.
    """
    X0, b = as_array(X0, "X0", ["T", "m"], dtype=np.float64)
    z, b = as_array(z, "z", [b["T"], "d"], b, dtype=np.float64)
    T, m = b["T"], b["m"]
    iterations = check_int("iterations", iterations, 0)
    free = np.ones(T, bool) if free is None else as_array(free, "free", [T], dtype=bool)[0].astype(bool)
    if len(cand_x) != T or len(cand_z) != T:
        raise ValueError(f"'cand_x' and 'cand_z' must hold one entry per frame ({T}), got {len(cand_x)} and "
                         f"{len(cand_z)}")
    if cand_w is not None and len(cand_w) != T:
        raise ValueError(f"'cand_w' must hold one entry per frame ({T}), got {len(cand_w)}")
    X = X0.copy()
    if iterations == 0 or not free.any():
        return X
    px = np.asarray(tables.prec_x, np.float64)
    ridge = 1e-9 * max(float(px.max()), float(np.max(tables.prec_d)), 1e-12)  # definite where π_x,i = 0
    P = np.where(free[:, None], px[None, :] + ridge, 0.0)  # [T, m] unary precisions (0 on given frames)
    factor = _SmootherFactor(smoother_blocks(tables, P), free)
    live = np.flatnonzero(free)
    # the candidates of the free frames grouped by count, with their descriptor term (fixed over the iterations)
    groups = {}
    for t in live:
        groups.setdefault(np.asarray(cand_x[t]).shape[0], []).append(t)
    sets: list[_CandidateGroup] = []
    for ts in groups.values():
        C = np.stack([np.asarray(cand_x[t], np.float64) for t in ts])  # [G, K, m]
        ez = np.empty(C.shape[:2])  # [G, K], frame by frame: no [G, K, d] array of descriptors
        for g, t in enumerate(ts):
            Zt = np.asarray(cand_z[t], np.float64)
            if Zt.shape[0] != C.shape[1]:
                raise ValueError("'cand_x' and 'cand_z' must pair each candidate with its descriptor, got "
                                 f"{C.shape[1]} poses and {Zt.shape[0]} descriptors")
            ez[g] = ((Zt - z[t][None, :]) ** 2).sum(1) / (2.0 * float(tables.var_z))
        if cand_w is not None:
            W = np.stack([np.asarray(cand_w[t], np.float64) for t in ts])  # [G, K]
            if W.shape != ez.shape:
                raise ValueError(f"'cand_w' must hold one log-weight per candidate, got {W.shape[1]} for "
                                 f"{ez.shape[1]} candidates")
            ez = ez - W
        sets.append(_CandidateGroup(frames=np.asarray(ts), x=C, ez=ez))
    for _ in range(iterations):
        mu = np.zeros((T, m))
        for g in sets:  # responsibilities at the current poses, then their means (in chunks of frames, so that the
            for a in range(0, len(g.frames), _CHUNK):  # [G, K, m] temporaries stay the size of one chunk)
                f, gx = g.frames[a:a + _CHUNK], g.x[a:a + _CHUNK]
                e = g.ez[a:a + _CHUNK] + 0.5 * (((gx - X[f][:, None, :]) ** 2) * px).sum(2)
                w = np.exp(-(e - e.min(1, keepdims=True)))
                mu[f] = np.einsum("gk,gkm->gm", w / w.sum(1, keepdims=True), gx)
        X = factor.solve(mu * P, X0)
    if heading_circle and m >= 2:
        r0 = np.linalg.norm(X0[:, :2], axis=1)
        r = np.linalg.norm(X[:, :2], axis=1)
        ok = free & (r > 1e-9 * np.maximum(r0, 1e-300))
        X[ok, :2] *= (r0[ok] / r[ok])[:, None]
        X[free & ~ok, :2] = X0[free & ~ok, :2]
    return X


def smoother_blocks(tables: HypothesisTables, P) -> SmootherBlocks:
    """The Hessian of Σ_t ½ ||x_t − μ_t||²_{diag P_t} + Σ_{t≥2} ½ ||x_t − f(x_{t-1}, x_{t-2})||²_{π_d} in block
    form (column poses; it is block-pentadiagonal), as :class:`SmootherBlocks`: ``D`` [T, m, m] the diagonal blocks
    H[t, t], ``E1`` [T−1, m, m] the blocks H[t+1, t] and ``E2`` [T−2, m, m] the blocks H[t+2, t] (H is symmetric).

    With the residual r_t = x_t − f(x_{t-1}, x_{t-2}) = a_0 x_t + a_1 x_{t-1} + a_2 x_{t-2} (a_0 = I,
    a_1 = −(2(I + A) + B), a_2 = I + A), frame t ≥ 2 adds a_iᵀ diag(π_d) a_j to H[t−i, t−j].

    Args:
        P: ndarray[T, m] ≥ 0, the unary precisions per frame.
    """
    P, b = as_array(P, "P", ["T", "m"], dtype=np.float64)
    T, m = b["T"], b["m"]
    pd = np.asarray(tables.prec_d, np.float64)
    IA = tables._IA_T.T
    a = [np.eye(m), -(2.0 * IA + tables._B_T.T), IA]
    Q = [[a[i].T @ (pd[:, None] * a[j]) for j in range(3)] for i in range(3)]
    D = np.zeros((T, m, m))
    D[np.arange(T)[:, None], np.arange(m)[None, :], np.arange(m)[None, :]] = P
    E1, E2 = np.zeros((max(T - 1, 0), m, m)), np.zeros((max(T - 2, 0), m, m))
    for t in range(2, T):
        for i in range(3):
            D[t - i] += Q[i][i]
        E1[t - 1] += Q[0][1]  # H[t, t-1]
        E1[t - 2] += Q[1][2]  # H[t-1, t-2]
        E2[t - 2] += Q[0][2]  # H[t, t-2]
    return SmootherBlocks(D=D, E1=E1, E2=E2)


class _SmootherFactor:
    """The block Cholesky factor of the smoother's Hessian (:func:`smoother_blocks`) with the frames that are not
    ``free`` held at given values: :meth:`solve` returns argmin of ½ xᵀHx − rhsᵀx over the free frames. A
    block-banded factorisation, O(T m³), made once for all the MM iterations (H does not change)."""

    def __init__(self, blocks: SmootherBlocks, free: np.ndarray):
        held = ~free
        # the blocks are edited at held frames and read again (by solve) only when there are some: copied and kept
        # then; otherwise the factor consumes them (a caller passes fresh blocks: smoother_blocks' result)
        D, E1, E2 = (b.copy() for b in blocks) if held.any() else blocks
        T, m = D.shape[0], D.shape[1]
        self.free, self.blocks = free, (blocks if held.any() else None)
        # a held frame: identity row and column (its value enters the right-hand side in solve)
        for t in np.flatnonzero(held):
            D[t] = np.eye(m)
            if t < T - 1:
                E1[t] = 0.0
            if t >= 1:
                E1[t - 1] = 0.0
            if t < T - 2:
                E2[t] = 0.0
            if t >= 2:
                E2[t - 2] = 0.0
        # factored in place: step t reads D[t], E1[t], E2[t] and the factor's earlier rows only, so each block is
        # overwritten by its factor block once read (the factor then takes the blocks' memory, not three more arrays)
        Li, L1, L2 = D, E1, E2  # Li[t]: inverse of the diagonal factor L[t, t]; L1[t] = L[t+1, t]; L2[t] = L[t+2, t]
        for t in range(T):
            S = D[t].copy()
            if t >= 1:
                S -= L1[t - 1] @ L1[t - 1].T
            if t >= 2:
                S -= L2[t - 2] @ L2[t - 2].T
            inv = np.linalg.inv(np.linalg.cholesky(S))
            if t + 1 < T:
                G = E1[t] - (L2[t - 1] @ L1[t - 1].T if t >= 1 else 0.0)
                L1[t] = G @ inv.T
            if t + 2 < T:
                L2[t] = E2[t] @ inv.T
            Li[t] = inv
        self.Li, self.L1, self.L2 = Li, L1, L2

    def solve(self, rhs: np.ndarray, given: np.ndarray) -> np.ndarray:
        """x [T, m] with the held frames at ``given`` [T, m] and H x = rhs on the free frames."""
        T = rhs.shape[0]
        held = ~self.free
        b = np.where(self.free[:, None], rhs, 0.0)
        g = np.where(held[:, None], given, 0.0)
        if held.any():  # move the held frames' coupling to the right-hand side: b −= H[:, held] g
            D, E1, E2 = self.blocks
            Hg = np.einsum("tij,tj->ti", D, g)
            Hg[1:] += np.einsum("tij,tj->ti", E1, g[:-1])
            Hg[:-1] += np.einsum("tji,tj->ti", E1, g[1:])
            Hg[2:] += np.einsum("tij,tj->ti", E2, g[:-2])
            Hg[:-2] += np.einsum("tji,tj->ti", E2, g[2:])
            b = np.where(self.free[:, None], b - Hg, g)
        Li, L1, L2 = self.Li, self.L1, self.L2
        y = np.zeros_like(b)
        for t in range(T):
            r = b[t].copy()
            if t >= 1:
                r -= L1[t - 1] @ y[t - 1]
            if t >= 2:
                r -= L2[t - 2] @ y[t - 2]
            y[t] = Li[t] @ r
        x = np.zeros_like(b)
        for t in range(T - 1, -1, -1):
            r = y[t].copy()
            if t + 1 < T:
                r -= L1[t].T @ x[t + 1]
            if t + 2 < T:
                r -= L2[t].T @ x[t + 2]
            x[t] = Li[t].T @ r
        return np.where(held[:, None], given, x)
