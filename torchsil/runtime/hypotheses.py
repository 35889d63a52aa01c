"""Multiple-hypothesis tracking over per-frame candidate poses (issue 10), torch-free (numpy only): the candidates,
their scores and the searches for a path through them.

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
roughly, and where the examples also hold the mirrored poses' own renders it must not tie with them.

σ_z² is the per-dimension variance of the descriptor around the training example of the true pose, and π_x
the inverse variance of the true pose around that example (the training set's quantisation). A candidate
that is itself a training example is scored mostly by its own descriptor distance; any other pose (e.g. the
output of the tracker's step) by its kernel distance to the examples.

**Transition V = −log p(x_t | x_{t-1}, x_{t-2})**: a Gaussian on the residual of the second-order dynamics
(paper eq. 2), ``V = ½ Σ_i π_d,i (x_t − f(x_{t-1}, x_{t-2}))_i²`` with π_d the inverse residual variances of
the dynamics on candidate paths (the residual of the dynamics along the best candidates, which includes the
candidates' quantisation, not only the dynamics' own one-step error).

σ_z², π_x, π_d and δ are measured on a validation sequence, where the truth is known
(:mod:`torchsil.runtime.calibration`), and carried with the examples in :class:`HypothesisTables`.

Why second order: the dynamics is second order, and the mirror branch differs from the true one mostly in the
*direction* of heading change (θ → −θ, or 180° − θ, turns a left turn into a right turn), which a first-order
(position only) cost does not see at the crossing. The exact second-order Viterbi runs over pairs of candidates:
K² states and K³ transitions per frame, ≈ 64 000 for K = 40 (20 nearest examples + their mirrors): cheap.

Functions (each beside a brute-force reference in ``tests/runtime/test_hypotheses.py``):

* :func:`squared_distances`, :func:`nearest_examples`, :func:`apply_mirror`, :func:`frame_candidates`: proposals;
* :func:`kde_unary`: U_t; :func:`transition_costs` / :func:`transition_cost`: V for all triples / given triples;
* :func:`viterbi_second_order`: the exact offline minimiser over the candidates (the offline path is then refined
  off the candidates, on the same cost, by :func:`torchsil.runtime.refinement.refine_path`);
* :func:`beam_search`: the online fixed-lag approximation with K hypotheses, which can also expand each
  hypothesis by a tracker step ``step(x_prev[B,m], x_prev2[B,m], z[B,d], empty[B]) -> (x[B,m], activity[B,p])``
  (:mod:`torchsil.runtime.sequence`'s step function); :class:`BeamSource` names where its poses come from;
* :class:`HypothesisTables`: what a model carries for these modes (examples, mirror map, noise scales, dynamics).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Callable, NamedTuple, Sequence

import numpy as np

from torchsil.runtime.checks import as_array, check_int, check_param

__all__ = ["nearest_to", "NEAREST_CHUNK", "nearest_examples", "apply_mirror", "frame_candidates", "Candidates", "kde_unary", "transition_costs",
           "transition_cost", "viterbi_second_order", "ViterbiPath", "beam_search", "BeamResult", "BeamSource",
           "Predict", "Step", "HypothesisTables", "MirrorMap", "squared_distances"]


#: the dynamics' prediction f(x_{t-1}, x_{t-2}): ndarray[B, m], ndarray[B, m] -> ndarray[B, m]
Predict = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: a tracker step (x_prev[B,m], x_prev2[B,m], z[B,d], empty[B]) -> (x[B,m], activity[B,p])
Step = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple]


# ---------------------------------------------------------------------- proposals
def squared_distances(z, z_train) -> np.ndarray:
    """||z_t − z_n||² for every frame and training example: [T, d], [N, d] → [T, N] (float64, clipped at 0)."""
    z, b = as_array(z, "z", ["T", "d"], dtype=np.float64)
    z_train, _ = as_array(z_train, "z_train", ["N", b["d"]], b, dtype=np.float64)
    d = (z ** 2).sum(1)[:, None] - 2.0 * z @ z_train.T + (z_train ** 2).sum(1)[None, :]
    return np.maximum(d, 0.0)


#: frames whose distances to every training example are held at once by :func:`nearest_to` (bounds its memory at
#: about NEAREST_CHUNK · N · 24 bytes, whatever the video's length)
NEAREST_CHUNK = 256


def nearest_to(z, z_train, k: int, chunk: int = NEAREST_CHUNK) -> np.ndarray:
    """The k training examples nearest each frame's z: :func:`nearest_examples` of :func:`squared_distances`,
    ``chunk`` frames at a time (so no ``[T, N]`` array is ever formed). Shape: ``[T, d]``, ``[N, d]`` → ``[T, k]``.

    Example:
        >>> z_train = np.array([[0.0], [1.0], [3.0]])
        >>> nearest_to(np.array([[0.9], [2.9]]), z_train, 2, chunk=1).tolist()
        [[1, 0], [2, 1]]
    """
    z, b = as_array(z, "z", ["T", "d"], dtype=np.float64)
    chunk = check_int("chunk", chunk, 1)
    out = np.zeros((b["T"], check_int("k", k, 1)), np.int64)
    for s in range(0, b["T"], chunk):
        out[s:s + chunk] = nearest_examples(squared_distances(z[s:s + chunk], z_train), k)
    return out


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


class MirrorMap(NamedTuple):
    """The front/back mirror of pose vectors, x ↦ ``sign * x[..., perm]`` (:func:`apply_mirror`,
    :func:`torchsil.mocap.mirror.mirror_map`).

    Attributes:
        perm: ndarray[m] int, the column each coordinate comes from. sign: ndarray[m], its sign.
    """

    perm: np.ndarray
    sign: np.ndarray


class Candidates(NamedTuple):
    """One frame's candidate poses and the descriptor each explains (the KDE's support, :func:`kde_unary`).

    Attributes:
        x: ndarray[K, m] float64, the poses (the examples first, then their mirrors when offered).
        z: ndarray[K, d] float64, their descriptors (a mirror's is its example's).
    """

    x: np.ndarray
    z: np.ndarray


def frame_candidates(idx, x_train, z_train, mirror: MirrorMap | tuple | None = None) -> Candidates:
    """Candidate poses of one frame: the given training examples and (with ``mirror=(perm, sign)``) their
    mirrors, each with the descriptor it explains.

    Args:
        idx: ndarray[P] int, training example indices (e.g. a row of :func:`nearest_examples`).
        x_train: ndarray[N, m], z_train: ndarray[N, d].

    Returns:
        :class:`Candidates` ``(x, z)``: x ndarray[K, m] and z ndarray[K, d] with K = P (no mirror) or 2P (examples
        first, then mirrors).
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
    return Candidates(x=X, z=Z)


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
class ViterbiPath(NamedTuple):
    """The result of :func:`viterbi_second_order`.

    Attributes:
        path: ndarray[T] int64, the chosen candidate index of each frame.
        cost: its total cost Σ_t unary[t][k_t] + Σ_{t≥2} transition(t)[k_{t-2}, k_{t-1}, k_t].
    """

    path: np.ndarray
    cost: float


def viterbi_second_order(unary: Sequence, transition: Callable[[int], np.ndarray]) -> ViterbiPath:
    """The path minimising Σ_t unary[t][k_t] + Σ_{t≥2} transition(t)[k_{t-2}, k_{t-1}, k_t], exactly.

    Dynamic programming over pairs (k_{t-1}, k_t): D_t[j, k] = u_t[k] + min_i (D_{t-1}[i, j] + V_t[i, j, k]).

    Args:
        unary: T arrays, unary[t] ndarray[K_t] (K_t ≥ 1 may differ per frame).
        transition: t ↦ ndarray[K_{t-2}, K_{t-1}, K_t] for t = 2 .. T-1 (e.g. :func:`transition_costs`).

    Returns:
        :class:`ViterbiPath` ``(path, cost)``: path ndarray[T] int64, the candidate index per frame, and its cost.

    Example:
        >>> u = [np.array([0.0, 1.0])] * 3
        >>> V = lambda t: np.zeros((2, 2, 2)) + 5 * np.eye(2)[None, :, ::-1]  # switching costs 5
        >>> viterbi_second_order(u, V).path.tolist()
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
        return ViterbiPath(path=np.array([k], dtype=np.int64), cost=float(us[0][k]))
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
        back.append(arg.astype(np.int16) if arg.size and arg.max() < 32767 else arg)  # 2 bytes an entry, not 8
    j, k = np.unravel_index(int(np.argmin(D)), D.shape)
    cost = float(D[j, k])
    path = [int(k), int(j)]
    for arg in reversed(back):
        i = int(arg[j, k])
        path.append(i)
        j, k = i, j
    return ViterbiPath(path=np.array(path[::-1], dtype=np.int64), cost=cost)


# ---------------------------------------------------------------------- online: fixed-lag beam search
class BeamSource(IntEnum):
    """Where a pose of :func:`beam_search` came from, when not from a candidate of its frame (a candidate is its
    index, ≥ 0); the values are what :attr:`BeamResult.source` holds."""

    STEP = -1   # the tracker's step from the hypothesis' last two poses
    COAST = -2  # a coast on the dynamics (an empty frame)
    INIT = -3   # the given initial pose (frames 0 and 1)


@dataclass
class BeamResult:
    """A beam-search track.

    Attributes:
        x: ndarray[T, m], the emitted poses (frame t emitted at frame t + lag, the last ``lag`` at the end).
        cost: the final best hypothesis' path cost.
        source: ndarray[T] int: the emitted pose's origin, ≥ 0 a candidate index of that frame, else a
            :class:`BeamSource`: −1 the step, −2 a coast on the dynamics (empty frame), −3 the given initial pose.
    """

    x: np.ndarray
    cost: float
    source: np.ndarray


class _Layer(NamedTuple):
    """The hypotheses kept at one frame (index 0 the cheapest), as back-pointers into the frame before."""

    x: np.ndarray       # [H, m] their poses at this frame
    parent: np.ndarray  # [H] int64, the hypothesis each extends at the frame before (−1: none)
    source: np.ndarray  # [H] int64, a candidate index of this frame or a BeamSource


class _Beam(NamedTuple):
    """The live hypotheses after a frame, cheapest first."""

    cost: np.ndarray  # [H] their path costs
    pair: np.ndarray  # [H, 2] int64, the candidate indices of their last two poses (k_{t-1}, k_t); −1: not one


class _Children(NamedTuple):
    """The expansions of the live hypotheses at one frame, before the beam keeps the best."""

    x: np.ndarray       # [C, m] the new last poses
    parent: np.ndarray  # [C] int64, the hypothesis expanded (−1: none, the first tracked frame)
    source: np.ndarray  # [C] int64, a candidate index or a BeamSource
    cost: np.ndarray    # [C] the path cost through the child
    cand: np.ndarray    # [C] int64, the candidate index the pair state recombines on (−1: never merged)

    @staticmethod
    def concat(parts: Sequence[_Children]) -> _Children:
        return _Children(x=np.concatenate([p.x for p in parts]),
                         parent=np.concatenate([p.parent for p in parts]).astype(np.int64),
                         source=np.concatenate([p.source for p in parts]).astype(np.int64),
                         cost=np.concatenate([p.cost for p in parts]),
                         cand=np.concatenate([p.cand for p in parts]).astype(np.int64))


@dataclass(frozen=True)
class _Expansion:
    """How :func:`beam_search` grows its hypotheses at a frame: its checked arguments (see there)."""

    candidates: Callable[[int], np.ndarray]
    unary: Callable[[int, np.ndarray], np.ndarray]
    predict: Predict
    prec: np.ndarray  # [m]
    step: Step | None
    z: np.ndarray | None  # [T, d] float64 with ``step``

    def children(self, t: int, empty: bool, beam: _Beam, history: Sequence[_Layer]) -> _Children:
        """Every hypothesis of ``beam`` extended to frame t: on an empty frame by a coast on the dynamics; else by
        each candidate of the frame and, with a step, by the step (the first tracked frame: the candidates alone)."""
        H = beam.cost.shape[0]
        if H:
            last = history[t - 1].x  # [H, m]
            last2 = history[t - 2].x[history[t - 1].parent] if t >= 2 else last
        if empty:
            if H == 0:
                raise ValueError(f"frame {t} is empty and no hypothesis exists yet: start on a non-empty frame "
                                 "or give 'init'")
            return self._coast(beam, last, last2)
        C, _ = as_array(self.candidates(t), f"candidates({t})", ["K", self.prec.shape[0]], dtype=np.float64)
        u = np.asarray(self.unary(t, C), dtype=np.float64) if C.shape[0] else np.zeros(0)
        if H == 0:
            Kc = C.shape[0]
            return _Children(x=C, parent=np.full(Kc, -1), source=np.arange(Kc), cost=u, cand=np.arange(Kc))
        parts = [self._by_candidates(t, C, u, beam, last, last2)]
        if self.step is not None:
            parts.append(self._by_step(t, beam, last, last2))
        return _Children.concat(parts)

    def _coast(self, beam: _Beam, last: np.ndarray, last2: np.ndarray) -> _Children:
        """Each hypothesis' dynamics prediction, at no cost (no unary, no V)."""
        H = beam.cost.shape[0]
        return _Children(x=np.asarray(self.predict(last, last2), dtype=np.float64), parent=np.arange(H),
                         source=np.full(H, BeamSource.COAST), cost=beam.cost.copy(), cand=np.full(H, -1))

    def _by_candidates(self, t: int, C: np.ndarray, u: np.ndarray, beam: _Beam, last: np.ndarray,
                       last2: np.ndarray) -> _Children:
        """Every (hypothesis, candidate) pair, hypothesis-major: parent cost + U_t + V (no V before frame 2)."""
        H, Kc = beam.cost.shape[0], C.shape[0]
        pi = np.repeat(np.arange(H), Kc)
        ci = np.tile(np.arange(Kc), H)
        v = transition_cost(self.predict, last2[pi], last[pi], C[ci], self.prec) if t >= 2 else np.zeros(pi.shape[0])
        return _Children(x=C[ci], parent=pi, source=ci, cost=beam.cost[pi] + u[ci] + v, cand=ci)

    def _by_step(self, t: int, beam: _Beam, last: np.ndarray, last2: np.ndarray) -> _Children:
        """Each hypothesis' tracker step from its last two poses, scored like a candidate."""
        H = beam.cost.shape[0]
        xs, _ = self.step(last, last2, np.repeat(self.z[t: t + 1], H, 0), np.zeros(H, dtype=bool))
        xs = np.asarray(xs, dtype=np.float64)
        us = np.asarray(self.unary(t, xs), dtype=np.float64)
        vs = transition_cost(self.predict, last2, last, xs, self.prec) if t >= 2 else np.zeros(H)
        return _Children(x=xs, parent=np.arange(H), source=np.full(H, BeamSource.STEP), cost=beam.cost + us + vs,
                         cand=np.full(H, -1))


def _select(kids: _Children, prev: np.ndarray, beam: int, min_separation: float) -> np.ndarray:
    """The children the beam keeps, cheapest first (ties: in order): finite costs only, one per pair state
    (``prev``[c], ``kids.cand``[c]) where both are candidates, none within ``min_separation`` (RMS) of a better
    kept one, at most ``beam``. Shape: -> ndarray[≤ beam] int64 indices into ``kids``."""
    order = np.argsort(kids.cost, kind="stable")
    keep, seen = [], set()
    for c in order:
        if not np.isfinite(kids.cost[c]):
            continue
        if kids.cand[c] >= 0 and prev[c] >= 0:  # recombination on the pair state (k_{t-1}, k_t)
            key = (int(prev[c]), int(kids.cand[c]))
            if key in seen:
                continue
            seen.add(key)
        if min_separation > 0 and keep:
            d = np.sqrt(((kids.x[keep] - kids.x[c]) ** 2).mean(1))
            if (d < min_separation).any():
                continue
        keep.append(c)
        if len(keep) == beam:
            break
    return np.array(keep, dtype=np.int64)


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
        :class:`BeamResult` (its ``source`` a candidate index or a :class:`BeamSource` per frame).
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
    grow = _Expansion(candidates=candidates, unary=unary, predict=predict, prec=prec, step=step, z=z)
    history: list[_Layer] = []  # per frame, the kept hypotheses
    if init is not None:
        init, _ = as_array(init, "init", [2, m], dtype=np.float64)
        start = min(2, T)
        for t in range(start):
            history.append(_Layer(x=init[t: t + 1], parent=np.array([0 if t else -1]),
                                  source=np.array([BeamSource.INIT], dtype=np.int64)))
        state = _Beam(cost=np.zeros(1), pair=np.array([[-1, -1]]))
    else:
        start = 0
        state = _Beam(cost=np.zeros(0), pair=np.zeros((0, 2), dtype=np.int64))
    out_x = np.zeros((T, m))
    out_src = np.zeros(T, dtype=np.int64)
    emitted = 0

    for t in range(start, T):
        kids = grow.children(t, bool(emp[t]), state, history)
        prev = state.pair[kids.parent, 1] if state.cost.shape[0] else np.full(kids.parent.shape[0], -1)
        keep = _select(kids, prev, K, min_separation)
        if keep.size == 0:
            raise FloatingPointError(f"every hypothesis at frame {t} has a non-finite cost")
        history.append(_Layer(x=kids.x[keep], parent=kids.parent[keep], source=kids.source[keep]))
        state = _Beam(cost=kids.cost[keep], pair=np.stack([prev[keep], kids.cand[keep]], 1))
        if t - L >= emitted:  # emit frame t - L (and anything before it not yet written, e.g. init frames)
            _emit(history, out_x, out_src, t, t - L, emitted)
            emitted = t - L + 1
    if emitted < T:
        _emit(history, out_x, out_src, T - 1, T - 1, emitted)
    return BeamResult(x=out_x, cost=float(state.cost[0]), source=out_src)


def _emit(history: Sequence[_Layer], out_x: np.ndarray, out_src: np.ndarray, t_now: int, t_last: int,
          t_first: int) -> None:
    """Write frames [t_first, t_last] of the best hypothesis at frame t_now (index 0: the cheapest)."""
    h = 0
    for t in range(t_now, t_first - 1, -1):
        if t <= t_last:
            out_x[t], out_src[t] = history[t].x[h], history[t].source[h]
        h = int(history[t].parent[h])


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
            against a rendered example's 1 (:meth:`candidate_log_weights`;
            :func:`torchsil.runtime.calibration.calibrate_copy_penalty` measures it). A copy borrows its example's
            descriptor, which the mirrored pose only roughly casts: where the examples hold the mirrored poses' own
            renders, a copy should not tie with them.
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
    def mirror(self) -> MirrorMap:
        """The mirror map as :class:`MirrorMap` (int64, float64), e.g. for :func:`frame_candidates`."""
        return MirrorMap(perm=np.asarray(self.perm, np.int64), sign=np.asarray(self.sign, np.float64))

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

    def candidates(self, idx) -> Candidates:
        """:func:`frame_candidates` of these examples, with the mirror when ``mirror_candidates`` (float64):
        ``idx`` ndarray[P] int in [0, N) → :class:`Candidates` x [P or 2P, m], z [P or 2P, d]."""
        X = self._x64[idx]
        if not self.mirror_candidates:
            return Candidates(x=X, z=self._z64[idx])
        perm, sign = self.mirror
        return Candidates(x=np.concatenate([X, X[:, perm] * sign]), z=np.concatenate([self._z64[idx], self._z64[idx]]))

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
