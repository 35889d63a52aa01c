"""Multiple-hypothesis tracking over per-frame candidate poses (issue 10), torch-free (numpy only).

The single closed-loop tracker commits to one branch at each ambiguous view (the front/back mirror of a
silhouette, :mod:`torchsil.mocap.mirror`) and never comes back. Here every frame offers a set of candidate
poses and a path through them is chosen by its posterior cost

    cost(x_0..x_{T-1}) = Σ_t U_t(x_t) + Σ_{t≥2} V(x_{t-2}, x_{t-1}, x_t)

**Unary U_t(x) = −log p(z_t | x)** (up to a constant per frame). The observation model is a kernel density on
the training pairs (z_n, x_n), augmented with their mirrors (z_n, M x_n) since a mirrored pose casts nearly the
same silhouette, restricted to the P examples nearest to z_t in descriptor distance (the rest carry negligible
weight)::

    p(x, z_t) ∝ Σ_n w_n N(z_t; z_n, σ_z² I) · N(x; x_n, diag(1/π_x))
    U_t(x) = −log Σ_n exp(log w_n − ||z_t − z_n||² / (2σ_z²) − ½ Σ_i π_x,i (x_i − x_n,i)²)

with w_n = 1 for an example and exp(−δ) for a copied mirror: the copy borrows a descriptor its pose casts only
roughly, and where the examples also hold the mirrored poses' own renders it must not tie with them. δ (the copy
penalty) is measured on the validation sequence too (:func:`calibrate_copy_penalty`).

σ_z² is the per-dimension variance of the descriptor around the training example of the true pose, and π_x
the inverse variance of the true pose around that example (the training set's quantisation); both are
measured on a validation sequence, where the truth is known (``benchmarks/tracking_study.py``). A candidate
that is itself a training example is scored mostly by its own descriptor distance; any other pose (e.g. the
output of the tracker's step) by its kernel distance to the examples.

**Transition V = −log p(x_t | x_{t-1}, x_{t-2})**: a Gaussian on the residual of the second-order dynamics
(paper eq. 2), ``V = ½ Σ_i π_d,i (x_t − f(x_{t-1}, x_{t-2}))_i²`` with π_d the inverse residual variances of
the dynamics on candidate paths (again measured on validation: the residual of the dynamics along the best
candidates, which includes the candidates' quantisation, not only the dynamics' own one-step error).

Why second order: the dynamics is second order, and the mirror branch differs from the true one mostly in the
*direction* of heading change (θ → −θ, or 180° − θ, turns a left turn into a right turn), which a first-order
(position only) cost does not see at the crossing. The exact second-order Viterbi runs over pairs of candidates:
K² states and K³ transitions per frame, ≈ 64 000 for K = 40 (20 nearest examples + their mirrors): cheap.

Functions (each beside a brute-force reference in ``tests/runtime/test_hypotheses.py``):

* :func:`nearest_examples`, :func:`apply_mirror`, :func:`frame_candidates`: proposals;
* :func:`kde_unary`: U_t; :func:`transition_costs` / :func:`transition_cost`: V for all triples / given triples;
* :func:`viterbi_second_order`: the exact offline minimiser over the candidates; :func:`refine_path`: the same cost
  lowered further off the candidates (continuous poses between them), :func:`path_cost` that cost;
* :func:`beam_search`: the online fixed-lag approximation with K hypotheses, which can also expand each
  hypothesis by a tracker step ``step(x_prev[B,m], x_prev2[B,m], z[B,d], empty[B]) -> (x[B,m], activity[B,p])``
  (:mod:`torchsil.runtime.sequence`'s step function).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from torchsil.runtime.checks import as_array, check_int, check_param

__all__ = ["nearest_examples", "apply_mirror", "frame_candidates", "kde_unary", "transition_costs",
           "transition_cost", "viterbi_second_order", "beam_search", "BeamResult", "Predict", "Step",
           "HypothesisTables", "squared_distances", "angle_rms", "calibrate_scores", "refine_path", "path_cost",
           "smoother_blocks", "copy_log_likelihood", "calibrate_copy_penalty", "COPY_PENALTIES",
           "dynamics_residual_var"]

#: the dynamics' prediction f(x_{t-1}, x_{t-2}): ndarray[B, m], ndarray[B, m] -> ndarray[B, m]
Predict = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: a tracker step (x_prev[B,m], x_prev2[B,m], z[B,d], empty[B]) -> (x[B,m], activity[B,p])
Step = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple]


# ---------------------------------------------------------------------- proposals
def nearest_examples(dist, k: int) -> np.ndarray:
    """The k training examples nearest each frame: indices [T, k], nearest first (ties: lower index first).

    Args:
        dist: ndarray[T, N] distances (any monotone measure) from each frame's z to each training z.
        k: how many (1 ≤ k ≤ N).

    Example:
        >>> nearest_examples(np.array([[3.0, 1.0, 2.0]]), 2).tolist()
        [[1, 2]]
    """
    dist, b = as_array(dist, "dist", ["T", "N"], dtype=np.float64)
    k = check_int("k", k, 1, b["N"])
    part = np.argpartition(dist, k - 1, axis=1)[:, :k] if k < b["N"] else np.tile(np.arange(b["N"]), (b["T"], 1))
    # sort the k by (distance, index): lexsort's last key is primary
    d = np.take_along_axis(dist, part, 1)
    order = np.lexsort((part, d), axis=1)
    # argpartition may split a tie at the k-th distance arbitrarily; settle it by index with a full sort there
    out = np.take_along_axis(part, order, 1)
    kth = np.take_along_axis(d, order, 1)[:, -1:]
    ties = (dist == kth).sum(1) > (np.take_along_axis(dist, out, 1) == kth).sum(1)
    for t in np.nonzero(ties)[0]:
        out[t] = np.lexsort((np.arange(b["N"]), dist[t]))[:k]
    return out.astype(np.int64)


def apply_mirror(x, perm, sign) -> np.ndarray:
    """The mirror pose ``sign * x[..., perm]`` (the map of :func:`torchsil.mocap.mirror.mirror_map`).

    Shape:
        x [..., m], perm [m] int, sign [m] -> [..., m].
    """
    x, b = as_array(x, "x", ["*", "m"], dtype=np.float64)
    perm, _ = as_array(perm, "perm", [b["m"]])
    if not np.issubdtype(perm.dtype, np.integer) or perm.min(initial=0) < 0 or perm.max(initial=0) >= b["m"]:
        raise ValueError(f"'perm' must hold integer column indices in [0, {b['m']}), got {perm!r}")
    sign, _ = as_array(sign, "sign", [b["m"]], dtype=np.float64)
    return x[..., perm] * sign


def frame_candidates(idx, x_train, z_train, mirror: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Candidate poses of one frame: the given training examples and (with ``mirror=(perm, sign)``) their
    mirrors, each with the descriptor it explains.

    Args:
        idx: ndarray[P] int, training example indices (e.g. a row of :func:`nearest_examples`).
        x_train: ndarray[N, m], z_train: ndarray[N, d].

    Returns:
        X ndarray[K, m] and Z ndarray[K, d] with K = P (no mirror) or 2P (examples first, then mirrors).
    """
    x_train, b = as_array(x_train, "x_train", ["N", "m"], dtype=np.float64)
    z_train, b = as_array(z_train, "z_train", [b["N"], "d"], b, dtype=np.float64)
    idx, _ = as_array(idx, "idx", ["P"])
    if not np.issubdtype(idx.dtype, np.integer) or idx.min(initial=0) < 0 or idx.max(initial=0) >= b["N"]:
        raise ValueError(f"'idx' must hold integer indices in [0, {b['N']}), got {idx!r}")
    X, Z = x_train[idx], z_train[idx]
    if mirror is not None:
        X = np.concatenate([X, apply_mirror(X, *mirror)])
        Z = np.concatenate([Z, Z])
    return X, Z


# ---------------------------------------------------------------------- scores
def kde_unary(z, x, z_support, x_support, var_z: float, prec_x, log_weight=None) -> np.ndarray:
    """U(x) = −log Σ_n exp(log w_n − ||z − z_n||²/(2 var_z) − ½ Σ_i prec_x,i (x_i − x_n,i)²) (module docstring).

    Args:
        z: ndarray[d], the frame's descriptor. x: ndarray[B, m], the poses to score.
        z_support: ndarray[P, d], x_support: ndarray[P, m]: the kernel centres (training pairs, mirrors included).
        var_z: σ_z² > 0. prec_x: ndarray[m] ≥ 0, the inverse variances π_x.
        log_weight: optional ndarray[P] ≤ 0, the centres' prior log-weights log w_n (e.g. −δ for copied mirrors,
            :meth:`HypothesisTables.candidate_log_weights`); None: all 0.

    Returns:
        ndarray[B], the costs (smaller = better explained).
    """
    z, b = as_array(z, "z", ["d"], dtype=np.float64)
    x, b = as_array(x, "x", ["B", "m"], b, dtype=np.float64)
    z_support, b = as_array(z_support, "z_support", ["P", b["d"]], b, dtype=np.float64)
    x_support, b = as_array(x_support, "x_support", [b["P"], b["m"]], b, dtype=np.float64)
    check_param("var_z", float(var_z), low=0.0, low_open=True)
    prec_x, _ = as_array(prec_x, "prec_x", [b["m"]], dtype=np.float64)
    if b["P"] == 0:
        raise ValueError("'z_support' must hold at least one kernel centre, got none")
    ez = ((z_support - z) ** 2).sum(1) / (2.0 * var_z)  # [P]
    if log_weight is not None:
        log_weight, _ = as_array(log_weight, "log_weight", [b["P"]], dtype=np.float64)
        ez = ez - log_weight
    wx = np.sqrt(prec_x)
    xs, xk = x * wx, x_support * wx
    ex = 0.5 * np.maximum((xs ** 2).sum(1)[:, None] - 2.0 * xs @ xk.T + (xk ** 2).sum(1)[None, :], 0.0)  # [B, P]
    e = ez[None, :] + ex
    lo = e.min(1, keepdims=True)
    return lo[:, 0] - np.log(np.exp(-(e - lo)).sum(1))


def transition_costs(predict: Predict, x2, x1, x0, prec) -> np.ndarray:
    """V for every triple: out[i, j, k] = ½ Σ π_d (x0[k] − f(x1[j], x2[i]))².

    Args:
        predict: the dynamics f(x_prev, x_prev2), batched over rows.
        x2: ndarray[K2, m] candidates at t−2; x1: ndarray[K1, m] at t−1; x0: ndarray[K0, m] at t.
        prec: ndarray[m] ≥ 0, the inverse residual variances π_d.

    Returns:
        ndarray[K2, K1, K0].
    """
    x2, b = as_array(x2, "x2", ["K2", "m"], dtype=np.float64)
    x1, b = as_array(x1, "x1", ["K1", b["m"]], b, dtype=np.float64)
    x0, b = as_array(x0, "x0", ["K0", b["m"]], b, dtype=np.float64)
    prec, _ = as_array(prec, "prec", [b["m"]], dtype=np.float64)
    K2, K1, m = b["K2"], b["K1"], b["m"]
    prev = np.broadcast_to(x1[None, :, :], (K2, K1, m)).reshape(-1, m)
    prev2 = np.broadcast_to(x2[:, None, :], (K2, K1, m)).reshape(-1, m)
    pred = np.asarray(predict(prev, prev2), dtype=np.float64)
    if pred.shape != (K2 * K1, m):
        raise ValueError(f"'predict' must return shape [{K2 * K1}, {m}], got {list(pred.shape)} instead")
    w = np.sqrt(prec)
    p, q = pred * w, x0 * w
    out = 0.5 * ((p ** 2).sum(1)[:, None] - 2.0 * p @ q.T + (q ** 2).sum(1)[None, :])
    return np.maximum(out, 0.0).reshape(K2, K1, -1)


def transition_cost(predict: Predict, x2, x1, x0, prec) -> np.ndarray:
    """V for given triples: out[b] = ½ Σ π_d (x0[b] − f(x1[b], x2[b]))²; all of shape [B, m] → [B]."""
    x2, b = as_array(x2, "x2", ["B", "m"], dtype=np.float64)
    x1, b = as_array(x1, "x1", [b["B"], b["m"]], b, dtype=np.float64)
    x0, b = as_array(x0, "x0", [b["B"], b["m"]], b, dtype=np.float64)
    prec, _ = as_array(prec, "prec", [b["m"]], dtype=np.float64)
    r = x0 - np.asarray(predict(x1, x2), dtype=np.float64)
    return 0.5 * (prec * r ** 2).sum(1)


# ---------------------------------------------------------------------- offline: exact Viterbi over pairs
def viterbi_second_order(unary: Sequence, transition: Callable[[int], np.ndarray]) -> tuple[np.ndarray, float]:
    """The path minimising Σ_t unary[t][k_t] + Σ_{t≥2} transition(t)[k_{t-2}, k_{t-1}, k_t], exactly.

    Dynamic programming over pairs (k_{t-1}, k_t): D_t[j, k] = u_t[k] + min_i (D_{t-1}[i, j] + V_t[i, j, k]).

    Args:
        unary: T arrays, unary[t] ndarray[K_t] (K_t ≥ 1 may differ per frame).
        transition: t ↦ ndarray[K_{t-2}, K_{t-1}, K_t] for t = 2 .. T-1 (e.g. :func:`transition_costs`).

    Returns:
        (path ndarray[T] int64, its cost).

    Example:
        >>> u = [np.array([0.0, 1.0])] * 3
        >>> V = lambda t: np.zeros((2, 2, 2)) + 5 * np.eye(2)[None, :, ::-1]  # switching costs 5
        >>> viterbi_second_order(u, V)[0].tolist()
        [0, 0, 0]
    """
    if len(unary) == 0:
        raise ValueError("'unary' must hold at least one frame, got none")
    us = []
    for t, u in enumerate(unary):
        u, _ = as_array(u, f"unary[{t}]", ["K"], dtype=np.float64)
        if u.shape[0] == 0:
            raise ValueError(f"'unary[{t}]' must hold at least one candidate, got none")
        us.append(u)
    T = len(us)
    if T == 1:
        k = int(np.argmin(us[0]))
        return np.array([k], dtype=np.int64), float(us[0][k])
    D = us[0][:, None] + us[1][None, :]  # [K0, K1]
    back = []
    for t in range(2, T):
        V = np.asarray(transition(t), dtype=np.float64)
        want = (us[t - 2].shape[0], us[t - 1].shape[0], us[t].shape[0])
        if V.shape != want:
            raise ValueError(f"'transition({t})' must have shape {list(want)}, got {list(V.shape)} instead")
        tot = D[:, :, None] + V  # [i, j, k]
        arg = tot.argmin(0)  # [j, k]
        D = np.take_along_axis(tot, arg[None], 0)[0] + us[t][None, :]
        back.append(arg)
    j, k = np.unravel_index(int(np.argmin(D)), D.shape)
    cost = float(D[j, k])
    path = [int(k), int(j)]
    for arg in reversed(back):
        i = int(arg[j, k])
        path.append(i)
        j, k = i, j
    return np.array(path[::-1], dtype=np.int64), cost


# ---------------------------------------------------------------------- offline: continuous refinement
def path_cost(tables: "HypothesisTables", z, X, cand_x: Sequence, cand_z: Sequence, free,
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


def refine_path(tables: "HypothesisTables", z, X0, cand_x: Sequence, cand_z: Sequence, free=None, *,
                iterations: int = 10, heading_circle: bool = True, cand_w: Sequence | None = None) -> np.ndarray:
    """Lower the offline cost further by moving the Viterbi path's poses off the candidates, into the continuous
    pose space between them (a majorise-minimise iteration on the same posterior).

    The path of :func:`viterbi_second_order` is restricted to the training examples offered per frame, so it
    carries their quantisation. Each iteration bounds the KDE unary U_t by Jensen's inequality at the current
    poses: with the responsibilities w_tn ∝ exp(−||z_t − z_n||²/(2σ_z²) − ½ Σ_i π_x,i (x_t,i − x_n,i)²) of frame
    t's candidates, U_t(x) ≤ ½ Σ_i π_x,i (x_i − μ_t,i)² + const with μ_t = Σ_n w_tn x_n (equality at the current
    pose). Minimising that bound plus the exact dynamics term is a linear-Gaussian smoothing problem,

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
    sets = []
    for ts in groups.values():
        C = np.stack([np.asarray(cand_x[t], np.float64) for t in ts])  # [G, K, m]
        Zc = np.stack([np.asarray(cand_z[t], np.float64) for t in ts])  # [G, K, d]
        if C.shape[:2] != Zc.shape[:2]:
            raise ValueError("'cand_x' and 'cand_z' must pair each candidate with its descriptor, got "
                             f"{C.shape[1]} poses and {Zc.shape[1]} descriptors")
        ez = ((Zc - z[ts][:, None, :]) ** 2).sum(2) / (2.0 * float(tables.var_z))  # [G, K]
        if cand_w is not None:
            W = np.stack([np.asarray(cand_w[t], np.float64) for t in ts])  # [G, K]
            if W.shape != ez.shape:
                raise ValueError(f"'cand_w' must hold one log-weight per candidate, got {W.shape[1]} for "
                                 f"{ez.shape[1]} candidates")
            ez = ez - W
        sets.append((np.asarray(ts), C, ez))
    for _ in range(iterations):
        mu = np.zeros((T, m))
        for ts, C, ez in sets:  # responsibilities at the current poses, then their means
            e = ez + 0.5 * (((C - X[ts][:, None, :]) ** 2) * px).sum(2)
            w = np.exp(-(e - e.min(1, keepdims=True)))
            mu[ts] = np.einsum("gk,gkm->gm", w / w.sum(1, keepdims=True), C)
        X = factor.solve(mu * P, X0)
    if heading_circle and m >= 2:
        r0 = np.linalg.norm(X0[:, :2], axis=1)
        r = np.linalg.norm(X[:, :2], axis=1)
        ok = free & (r > 1e-9 * np.maximum(r0, 1e-300))
        X[ok, :2] *= (r0[ok] / r[ok])[:, None]
        X[free & ~ok, :2] = X0[free & ~ok, :2]
    return X


def smoother_blocks(tables: "HypothesisTables", P) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Hessian of Σ_t ½ ||x_t − μ_t||²_{diag P_t} + Σ_{t≥2} ½ ||x_t − f(x_{t-1}, x_{t-2})||²_{π_d} in block
    form (column poses; it is block-pentadiagonal): ``D`` [T, m, m] the diagonal blocks H[t, t], ``E1`` [T−1, m, m]
    the blocks H[t+1, t] and ``E2`` [T−2, m, m] the blocks H[t+2, t] (H is symmetric).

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
    return D, E1, E2


class _SmootherFactor:
    """The block Cholesky factor of the smoother's Hessian (:func:`smoother_blocks`) with the frames that are not
    ``free`` held at given values: :meth:`solve` returns argmin of ½ xᵀHx − rhsᵀx over the free frames. A
    block-banded factorisation, O(T m³), made once for all the MM iterations (H does not change)."""

    def __init__(self, blocks, free: np.ndarray):
        D, E1, E2 = (b.copy() for b in blocks)
        T, m = D.shape[0], D.shape[1]
        self.free, self.blocks = free, blocks
        held = ~free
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
        Li = np.zeros((T, m, m))  # inverse of the diagonal factor L[t, t]
        L1 = np.zeros_like(E1)     # L[t+1, t]
        L2 = np.zeros_like(E2)     # L[t+2, t]
        for t in range(T):
            S = D[t].copy()
            if t >= 1:
                S -= L1[t - 1] @ L1[t - 1].T
            if t >= 2:
                S -= L2[t - 2] @ L2[t - 2].T
            Li[t] = np.linalg.inv(np.linalg.cholesky(S))
            if t + 1 < T:
                G = E1[t] - (L2[t - 1] @ L1[t - 1].T if t >= 1 else 0.0)
                L1[t] = G @ Li[t].T
            if t + 2 < T:
                L2[t] = E2[t] @ Li[t].T
        self.Li, self.L1, self.L2 = Li, L1, L2

    def solve(self, rhs: np.ndarray, given: np.ndarray) -> np.ndarray:
        """x [T, m] with the held frames at ``given`` [T, m] and H x = rhs on the free frames."""
        D, E1, E2 = self.blocks
        T = rhs.shape[0]
        held = ~self.free
        b = np.where(self.free[:, None], rhs, 0.0)
        g = np.where(held[:, None], given, 0.0)
        if held.any():  # move the held frames' coupling to the right-hand side: b −= H[:, held] g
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


# ---------------------------------------------------------------------- online: fixed-lag beam search
@dataclass
class BeamResult:
    """A beam-search track.

    Attributes:
        x: ndarray[T, m], the emitted poses (frame t emitted at frame t + lag, the last ``lag`` at the end).
        cost: the final best hypothesis' path cost.
        source: ndarray[T] int: the emitted pose's origin, ≥ 0 a candidate index of that frame, −1 the step,
            −2 a coast on the dynamics (empty frame), −3 the given initial pose.
    """

    x: np.ndarray
    cost: float
    source: np.ndarray


def beam_search(T: int, candidates: Callable[[int], np.ndarray], unary: Callable[[int, np.ndarray], np.ndarray],
                predict: Predict, prec, *, beam: int = 10, lag: int = 10, step: Step | None = None, z=None,
                empty=None, init=None, min_separation: float = 0.0) -> BeamResult:
    """Online multiple-hypothesis tracking with K = ``beam`` pose histories and a fixed output lag.

    At each frame t every hypothesis (a pose history, held as back-pointers) is expanded by each candidate of
    frame t and, with ``step``, by the tracker's own step from its last two poses; children are scored by
    parent cost + ``unary(t, x)`` + V (:func:`transition_cost`; none before the third frame); children with the
    same last two candidates are merged (the cheaper survives: with ``beam`` ≥ K² and ``lag`` ≥ T this is
    exactly :func:`viterbi_second_order`); the best ``beam`` are kept, greedily skipping a child within
    ``min_separation`` (RMS over coordinates) of a better kept one. After frame t the frame t − lag of the best
    hypothesis is emitted and never revised.

    Args:
        T: number of frames.
        candidates: t ↦ ndarray[K_t, m], the frame's candidate poses (ignored on empty frames).
        unary: (t, x ndarray[B, m]) ↦ ndarray[B], U_t (e.g. :func:`kde_unary` on the frame's support).
        predict: the dynamics f(x_prev, x_prev2) for V (and for coasting on empty frames).
        prec: ndarray[m], π_d of V.
        beam: K ≥ 1 hypotheses. lag: L ≥ 0 frames of output delay.
        step: optional tracker step; needs ``z`` ndarray[T, d] (and ``empty``).
        empty: optional ndarray[T] bool: frames without a silhouette coast on ``predict`` (no unary, no V).
        init: optional ndarray[2, m], the poses of frames 0 and 1 (then tracking starts at frame 2).
        min_separation: ≥ 0, in the units of x.

    Returns:
        :class:`BeamResult`.
    """
    T = check_int("T", T, 1)
    K = check_int("beam", beam, 1)
    L = check_int("lag", lag, 0)
    check_param("min_separation", float(min_separation), low=0.0)
    prec = np.asarray(prec, dtype=np.float64)
    m = prec.shape[0] if prec.ndim == 1 else None
    if m is None:
        raise ValueError(f"'prec' must have shape [m], got {list(prec.shape)} instead")
    emp = np.zeros(T, dtype=bool)
    if empty is not None:
        emp, _ = as_array(empty, "empty", [T], dtype=bool)
    if step is not None:
        if z is None:
            raise ValueError("'z' must be given (ndarray[T, d]) when 'step' is")
        z, _ = as_array(z, "z", [T, "d"], dtype=np.float64)
    start = 0
    # per frame: poses [H, m], parents [H], sources [H], ids [H] (candidate index or -1: unique)
    poses: list[np.ndarray] = []
    parents: list[np.ndarray] = []
    sources: list[np.ndarray] = []
    if init is not None:
        init, _ = as_array(init, "init", [2, m], dtype=np.float64)
        for t in range(min(2, T)):
            poses.append(init[t: t + 1])
            parents.append(np.array([0 if t else -1]))
            sources.append(np.array([-3]))
        cost = np.zeros(1)
        ids = np.array([[-1, -1]])
        start = min(2, T)
    else:
        cost = np.zeros(0)
        ids = np.zeros((0, 2), dtype=np.int64)
    out_x = np.zeros((T, m))
    out_src = np.zeros(T, dtype=np.int64)
    emitted = 0

    for t in range(start, T):
        H = cost.shape[0]
        if H:
            last = poses[t - 1]  # [H, m]
            last2 = poses[t - 2][parents[t - 1]] if t >= 2 else last
        kids_x, kids_parent, kids_src, kids_cost, kids_id = [], [], [], [], []
        if emp[t]:
            if H == 0:
                raise ValueError(f"frame {t} is empty and no hypothesis exists yet: start on a non-empty frame "
                                 "or give 'init'")
            kids_x.append(np.asarray(predict(last, last2), dtype=np.float64))
            kids_parent.append(np.arange(H))
            kids_src.append(np.full(H, -2))
            kids_cost.append(cost.copy())
            kids_id.append(np.full(H, -1))
        else:
            C, _ = as_array(candidates(t), f"candidates({t})", ["K", m], dtype=np.float64)
            Kc = C.shape[0]
            u = np.asarray(unary(t, C), dtype=np.float64) if Kc else np.zeros(0)
            if H == 0:
                kids_x.append(C)
                kids_parent.append(np.full(Kc, -1))
                kids_src.append(np.arange(Kc))
                kids_cost.append(u)
                kids_id.append(np.arange(Kc))
            else:
                pi = np.repeat(np.arange(H), Kc)
                ci = np.tile(np.arange(Kc), H)
                v = transition_cost(predict, last2[pi], last[pi], C[ci], prec) if t >= 2 \
                    else np.zeros(pi.shape[0])
                kids_x.append(C[ci])
                kids_parent.append(pi)
                kids_src.append(ci)
                kids_cost.append(cost[pi] + u[ci] + v)
                kids_id.append(ci)
                if step is not None:
                    xs, _ = step(last, last2, np.repeat(z[t: t + 1], H, 0), np.zeros(H, dtype=bool))
                    xs = np.asarray(xs, dtype=np.float64)
                    us = np.asarray(unary(t, xs), dtype=np.float64)
                    vs = transition_cost(predict, last2, last, xs, prec) if t >= 2 else np.zeros(H)
                    kids_x.append(xs)
                    kids_parent.append(np.arange(H))
                    kids_src.append(np.full(H, -1))
                    kids_cost.append(cost + us + vs)
                    kids_id.append(np.full(H, -1))
        kx = np.concatenate(kids_x)
        kp = np.concatenate(kids_parent).astype(np.int64)
        ks = np.concatenate(kids_src).astype(np.int64)
        kc = np.concatenate(kids_cost)
        kid = np.concatenate(kids_id).astype(np.int64)
        prev_id = ids[kp, 1] if H else np.full(kp.shape[0], -1)
        order = np.argsort(kc, kind="stable")
        keep, seen = [], set()
        for c in order:
            if not np.isfinite(kc[c]):
                continue
            if kid[c] >= 0 and prev_id[c] >= 0:  # recombination on the pair state (k_{t-1}, k_t)
                key = (int(prev_id[c]), int(kid[c]))
                if key in seen:
                    continue
                seen.add(key)
            if min_separation > 0 and keep:
                d = np.sqrt(((kx[keep] - kx[c]) ** 2).mean(1))
                if (d < min_separation).any():
                    continue
            keep.append(c)
            if len(keep) == K:
                break
        if not keep:
            raise FloatingPointError(f"every hypothesis at frame {t} has a non-finite cost")
        keep = np.array(keep)
        poses.append(kx[keep])
        parents.append(kp[keep])
        sources.append(ks[keep])
        cost = kc[keep]
        ids = np.stack([prev_id[keep], kid[keep]], 1)
        if t - L >= emitted:  # emit frame t - L (and anything before it not yet written, e.g. init frames)
            _emit(poses, parents, sources, out_x, out_src, t, t - L, emitted)
            emitted = t - L + 1
    if emitted < T:
        _emit(poses, parents, sources, out_x, out_src, T - 1, T - 1, emitted)
    return BeamResult(x=out_x, cost=float(cost[0]), source=out_src)


def _emit(poses, parents, sources, out_x, out_src, t_now: int, t_last: int, t_first: int) -> None:
    """Write frames [t_first, t_last] of the best hypothesis at frame t_now (index 0: the cheapest)."""
    h = 0
    for t in range(t_now, t_first - 1, -1):
        if t <= t_last:
            out_x[t], out_src[t] = poses[t][h], sources[t][h]
        h = int(parents[t][h])


# ---------------------------------------------------------------------- what a model carries for these modes
@dataclass(frozen=True)
class HypothesisTables:
    """The data the multiple-hypothesis modes need, as plain numpy (one definition for both trackers).

    Attributes:
        z: ndarray[N, d] float32, the training descriptors the candidates come from.
        x: ndarray[N, m] float32, their poses.
        perm, sign: the mirror map (:func:`torchsil.mocap.mirror.mirror_map`): ndarray[m] int64, ndarray[m].
        var_z: σ_z² of :func:`kde_unary`. prec_x: ndarray[m], π_x. prec_d: ndarray[m], π_d of V.
        A, B: ndarray[m, m], the dynamics f(x1, x2) = (I + A)(2 x1 − x2) + B x1 (paper eq. 2).
        mirror_candidates: offer each nearest example's mirror as a candidate too, scored with the example's own
            descriptor (True: the examples are rendered poses only). False: the examples already hold the
            mirrored poses with the descriptors of their own renders, so the nearest-example search finds either
            branch by what it looks like.
        copy_penalty: δ ≥ 0, the prior log-odds against a copied mirror: its kernel in the KDE weighs exp(−δ)
            against a rendered example's 1 (:meth:`candidate_log_weights`; :func:`calibrate_copy_penalty` measures
            it). A copy borrows its example's descriptor, which the mirrored pose only roughly casts: where the
            examples hold the mirrored poses' own renders, a copy should not tie with them.
    """

    z: np.ndarray
    x: np.ndarray
    perm: np.ndarray
    sign: np.ndarray
    var_z: float
    prec_x: np.ndarray
    prec_d: np.ndarray
    A: np.ndarray
    B: np.ndarray
    mirror_candidates: bool = True
    copy_penalty: float = 0.0

    def __post_init__(self):
        _, b = as_array(self.z, "z", ["N", "d"])
        _, b = as_array(self.x, "x", [b["N"], "m"], b)
        as_array(self.sign, "sign", [b["m"]], b)
        as_array(self.perm, "perm", [b["m"]], b)
        as_array(self.prec_x, "prec_x", [b["m"]], b)
        as_array(self.prec_d, "prec_d", [b["m"]], b)
        as_array(self.A, "A", [b["m"], b["m"]], b)
        as_array(self.B, "B", [b["m"], b["m"]], b)
        check_param("var_z", float(self.var_z), low=0.0, low_open=True)
        check_param("copy_penalty", float(self.copy_penalty), low=0.0, high=math.inf, high_open=True)
        # float64 working copies, made once: the modes index them at every frame (checked above, so the per-frame
        # paths below skip the argument checks of frame_candidates)
        object.__setattr__(self, "_x64", np.ascontiguousarray(self.x, np.float64))
        object.__setattr__(self, "_z64", np.ascontiguousarray(self.z, np.float64))
        m = self._x64.shape[1]
        object.__setattr__(self, "_IA_T", np.ascontiguousarray((np.eye(m) + np.asarray(self.A, np.float64)).T))
        object.__setattr__(self, "_B_T", np.ascontiguousarray(np.asarray(self.B, np.float64).T))

    @property
    def mirror(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.perm, np.int64), np.asarray(self.sign, np.float64)

    def predict(self, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
        """f(x_{t-1}, x_{t-2}) = (I + A)(2 x1 − x2) + B x1 on rows [B, m] in float64 (the :data:`Predict`
        contract)."""
        x1 = np.asarray(x1, np.float64)
        return (2.0 * x1 - np.asarray(x2, np.float64)) @ self._IA_T + x1 @ self._B_T

    def transition_costs(self, x2: np.ndarray, x1: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """:func:`transition_costs` with these dynamics and π_d, for float64 candidates [K2, m], [K1, m], [K0, m]
        → [K2, K1, K0], without forming the K2·K1 predictions: f(x1, x2) = x1 M1 − x2 M2 with M1 = 2(I + A)ᵀ + Bᵀ,
        M2 = (I + A)ᵀ, so with w = √π_d, a = x0 w, b = (x1 M1) w, c = (x2 M2) w the residual of (i, j, k) is
        a_k − b_j + c_i and its squared norm expands into three norms and three small matrix products."""
        w = np.sqrt(np.asarray(self.prec_d, np.float64))
        a = x0 * w
        b = (x1 @ (2.0 * self._IA_T + self._B_T)) * w
        c = (x2 @ self._IA_T) * w
        out = ((a * a).sum(1)[None, None, :] + (b * b).sum(1)[None, :, None] + (c * c).sum(1)[:, None, None]
               - 2.0 * (b @ a.T)[None, :, :] + 2.0 * (c @ a.T)[:, None, :] - 2.0 * (c @ b.T)[:, :, None])
        return 0.5 * np.maximum(out, 0.0)

    def candidates(self, idx) -> tuple[np.ndarray, np.ndarray]:
        """:func:`frame_candidates` of these examples, with the mirror when ``mirror_candidates`` (float64):
        ``idx`` ndarray[P] int in [0, N) → X [P or 2P, m], Z [P or 2P, d]."""
        X = self._x64[idx]
        if not self.mirror_candidates:
            return X, self._z64[idx]
        perm, sign = self.mirror
        return np.concatenate([X, X[:, perm] * sign]), np.concatenate([self._z64[idx], self._z64[idx]])

    def candidate_log_weights(self, n_examples: int) -> np.ndarray:
        """The KDE prior log-weights of :meth:`candidates` for ``n_examples`` examples (:func:`kde_unary`'s
        ``log_weight``): 0 for the examples, −``copy_penalty`` for their copied mirrors (when ``mirror_candidates``).

        Shape: -> ndarray[P or 2P] float64.
        """
        w = np.zeros(n_examples, np.float64)
        if not self.mirror_candidates:
            return w
        return np.concatenate([w, np.full(n_examples, -float(self.copy_penalty))])

    def arrays(self) -> dict[str, np.ndarray]:
        """The fields as arrays (for ``np.savez``; :meth:`from_arrays` reads them back)."""
        return {"z": np.asarray(self.z, np.float32), "x": np.asarray(self.x, np.float32),
                "perm": np.asarray(self.perm, np.int64), "sign": np.asarray(self.sign, np.float32),
                "var_z": np.asarray(self.var_z, np.float64), "prec_x": np.asarray(self.prec_x, np.float64),
                "prec_d": np.asarray(self.prec_d, np.float64), "A": np.asarray(self.A, np.float64),
                "B": np.asarray(self.B, np.float64),
                "mirror_candidates": np.asarray(bool(self.mirror_candidates)),
                "copy_penalty": np.asarray(float(self.copy_penalty), np.float64)}

    @classmethod
    def from_arrays(cls, arrays) -> "HypothesisTables":
        missing = [k for k in ("z", "x", "perm", "sign", "var_z", "prec_x", "prec_d", "A", "B") if k not in arrays]
        if missing:
            raise ValueError(f"'arrays' lacks the hypothesis tables {missing}")
        return cls(z=np.asarray(arrays["z"]), x=np.asarray(arrays["x"]), perm=np.asarray(arrays["perm"], np.int64),
                   sign=np.asarray(arrays["sign"]), var_z=float(arrays["var_z"]), prec_x=np.asarray(arrays["prec_x"]),
                   prec_d=np.asarray(arrays["prec_d"]), A=np.asarray(arrays["A"]), B=np.asarray(arrays["B"]),
                   mirror_candidates=bool(arrays["mirror_candidates"]) if "mirror_candidates" in arrays else True,
                   copy_penalty=float(arrays["copy_penalty"]) if "copy_penalty" in arrays else 0.0)  # older: 0


def squared_distances(z, z_train) -> np.ndarray:
    """||z_t − z_n||² for every frame and training example: [T, d], [N, d] → [T, N] (float64, clipped at 0)."""
    z, b = as_array(z, "z", ["T", "d"], dtype=np.float64)
    z_train, _ = as_array(z_train, "z_train", ["N", b["d"]], b, dtype=np.float64)
    d = (z ** 2).sum(1)[:, None] - 2.0 * z @ z_train.T + (z_train ** 2).sum(1)[None, :]
    return np.maximum(d, 0.0)


def angle_rms(X, x_true) -> np.ndarray:
    """RMS over angles of the wrapped difference in degrees (heading via atan2 of x[:2]): [K, m] vs [m] → [K]."""
    def ang(x):
        return np.concatenate([np.degrees(np.arctan2(x[..., 1], x[..., 0]))[..., None], x[..., 2:]], -1)
    d = ang(np.asarray(X, np.float64)) - ang(np.asarray(x_true, np.float64))[None]
    d = (d + 180.0) % 360.0 - 180.0
    return np.sqrt((d ** 2).mean(-1))


def calibrate_scores(z_val, x_val, z_train, x_train, mirror, predict: Predict, nearest: int = 20,
                     floor: float = 1e-2, dynamics_var=None) -> dict:
    """σ_z², π_x and π_d measured on a validation sequence along its oracle candidates (module docstring).

    The oracle candidate of a frame is the one (of its ``nearest`` training examples and their mirrors) nearest
    the true pose (:func:`angle_rms`); σ_z² is the mean per-dimension squared descriptor distance to it, π_x the
    inverse per-coordinate variance of the truth around it, π_d the inverse variance of the dynamics residual
    along the oracle path (variances floored at ``floor``, and the dynamics residual's at ``dynamics_var``).

    Args:
        z_val: ndarray[T, d], x_val: ndarray[T, m] (T ≥ 3); z_train: ndarray[N, d], x_train: ndarray[N, m].
        mirror: (perm, sign) or None. predict: the dynamics. nearest: P ≥ 1.
        dynamics_var: optional ndarray[m] ≥ 0, a floor for the dynamics residual's variance: the dynamics' own
            one-step residual on the true training sequences (:func:`dynamics_residual_var`). A validation walk
            holds still what a training run moves (the arms, the turn rate); from it alone, π_d would forbid those
            motions in any test that has them.

    Returns:
        {"var_z": float, "prec_x": ndarray[m], "prec_d": ndarray[m], "oracle_error": mean angle RMS (deg),
        "dynamics_floored": the number of coordinates whose π_d ``dynamics_var`` lowered}.
    """
    z_val, b = as_array(z_val, "z_val", ["T", "d"], dtype=np.float64)
    x_val, b = as_array(x_val, "x_val", [b["T"], "m"], b, dtype=np.float64)
    if b["T"] < 3:
        raise ValueError(f"'z_val' must hold at least 3 frames (the dynamics residual needs them), got {b['T']}")
    z_train, b = as_array(z_train, "z_train", ["N", b["d"]], b, dtype=np.float64)
    x_train, _ = as_array(x_train, "x_train", [b["N"], b["m"]], b, dtype=np.float64)
    idx = nearest_examples(squared_distances(z_val, z_train), check_int("nearest", nearest, 1, b["N"]))
    xo, zo, err = [], [], []
    for t in range(b["T"]):
        X, Z = frame_candidates(idx[t], x_train, z_train, mirror)
        e = angle_rms(X, x_val[t])
        k = int(np.argmin(e))
        xo.append(X[k])
        zo.append(Z[k])
        err.append(e[k])
    xo, zo = np.stack(xo), np.stack(zo)
    var_z = float(((z_val - zo) ** 2).sum(1).mean() / b["d"])
    prec_x = 1.0 / np.maximum(((x_val - xo) ** 2).mean(0), floor)
    r = xo[2:] - np.asarray(predict(xo[1:-1], xo[:-2]), np.float64)
    var_d = np.maximum((r ** 2).mean(0), floor)
    floored = 0
    if dynamics_var is not None:
        dynamics_var, _ = as_array(dynamics_var, "dynamics_var", [b["m"]], dtype=np.float64)
        if not np.all(np.isfinite(dynamics_var)) or np.any(dynamics_var < 0):
            raise ValueError("'dynamics_var' must be finite and >= 0")
        floored = int((dynamics_var > var_d).sum())
        var_d = np.maximum(var_d, dynamics_var)
    prec_d = 1.0 / var_d
    return {"var_z": max(var_z, 1e-12), "prec_x": prec_x, "prec_d": prec_d, "oracle_error": float(np.mean(err)),
            "dynamics_floored": floored}


#: the copy penalties δ (nats) :func:`calibrate_copy_penalty` chooses among: 0 (a copy counts as an example) to
#: 20 (a copy's kernel weighs e⁻²⁰: it only carries a frame no example explains)
COPY_PENALTIES = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0)


def copy_log_likelihood(z_val, x_val, tables: "HypothesisTables", penalties=COPY_PENALTIES,
                        nearest: int = 20) -> np.ndarray:
    """The validation log-likelihood of the true poses under the candidate KDE, per copy penalty δ.

    For each frame t, the candidates of the ``nearest`` training examples nearest to z_t (and their copied
    mirrors, weighed exp(−δ)) give the conditional density of the pose (module docstring, without its constant)

        log p_δ(x_t | z_t) = log Σ_n w_n exp(−½ Σ_i π_x,i (x_t,i − x_n,i)²) − log Σ_n w_n,
        w_n = exp(−||z_t − z_n||²/(2σ_z²) − δ [n is a copy]),

    summed over the frames. δ = 0 scores a copy like the example it mirrors; a large δ leaves the copies only
    the frames that no example explains.

    Args:
        z_val: ndarray[T, d], x_val: ndarray[T, m], the validation sequence and its true poses.
        tables: the hypothesis tables (their σ_z², π_x and mirror map; ``copy_penalty`` is ignored).
        penalties: the δ ≥ 0 to score. nearest: examples per frame (clipped to the number of examples).

    Returns:
        ndarray[len(penalties)] float64.
    """
    z_val, b = as_array(z_val, "z_val", ["T", "d"], dtype=np.float64)
    x_val, b = as_array(x_val, "x_val", [b["T"], "m"], b, dtype=np.float64)
    as_array(tables.z, "tables.z", ["N", b["d"]])
    pen = np.asarray(penalties, np.float64).reshape(-1)
    if pen.size == 0 or not np.all(np.isfinite(pen)) or np.any(pen < 0):
        raise ValueError(f"'penalties' must be finite values >= 0, got {penalties!r}")
    P = min(check_int("nearest", nearest, 1), int(tables.z.shape[0]))
    idx = nearest_examples(squared_distances(z_val, tables.z), P)
    total = np.zeros(pen.size)
    px = np.asarray(tables.prec_x, np.float64)
    for t in range(b["T"]):
        X, Z = tables.candidates(idx[t])
        ez = ((Z - z_val[t]) ** 2).sum(1) / (2.0 * float(tables.var_z))  # [K]
        ex = 0.5 * (((X - x_val[t]) ** 2) * px).sum(1)  # [K]
        copy = np.zeros(X.shape[0])
        if tables.mirror_candidates:
            copy[P:] = 1.0
        a = -ez[None, :] - pen[:, None] * copy[None, :]  # [G, K] log w_n
        lo = a.max(1, keepdims=True)
        norm = lo[:, 0] + np.log(np.exp(a - lo).sum(1))
        b_ = a - ex[None, :]
        hi = b_.max(1, keepdims=True)
        total += hi[:, 0] + np.log(np.exp(b_ - hi).sum(1)) - norm
    return total


def calibrate_copy_penalty(z_val, x_val, tables: "HypothesisTables", penalties=COPY_PENALTIES,
                           nearest: int = 20) -> dict:
    """The copy penalty δ of ``penalties`` that maximises :func:`copy_log_likelihood` on a validation sequence
    (the first of equal maxima, so the smallest).

    The copied mirrors are the modes' answer to poses the training set shows only mirrored (a right turn from
    left-turn examples); where the examples hold the mirrored poses themselves (a symmetric training set, seen
    from many views) the copies are a second, wrong vote on the branch, which the truth then does not favour.
    This measures which is the case on data with known poses, like σ_z² and π_x (:func:`calibrate_scores`).

    Returns:
        {"copy_penalty": δ, "log_likelihood": {δ: value}} (0 and an empty table without copied mirrors).
    """
    if not tables.mirror_candidates:
        return {"copy_penalty": 0.0, "log_likelihood": {}}
    ll = copy_log_likelihood(z_val, x_val, tables, penalties, nearest)
    pen = [float(p) for p in np.asarray(penalties, np.float64).reshape(-1)]
    return {"copy_penalty": pen[int(np.argmax(ll))], "log_likelihood": {p: float(v) for p, v in zip(pen, ll)}}


def dynamics_residual_var(x_seqs: Sequence, predict: Predict) -> np.ndarray | None:
    """The per-coordinate mean squared one-step residual x_t − f(x_{t-1}, x_{t-2}) of the dynamics along true pose
    sequences (each ndarray[T_i, m]; those under 3 frames add nothing), or None when no sequence has 3 frames.

    Shape: -> ndarray[m].
    """
    total, count = None, 0
    for i, x in enumerate(x_seqs):
        x, _ = as_array(x, f"x_seqs[{i}]", ["T", "m"], dtype=np.float64)
        if x.shape[0] < 3:
            continue
        r = x[2:] - np.asarray(predict(x[1:-1], x[:-2]), np.float64)
        total = (r * r).sum(0) if total is None else total + (r * r).sum(0)
        count += r.shape[0]
    return None if total is None else total / count
