"""The sequence loop of the tracker (paper §3, §6), written once, torch-free: any batched step function plugs in.

A *step* is one frame of tracking on a batch of states, state in and state out::

    step(x_prev [B, m], x_prev2 [B, m], z [B, d], empty [B] bool) -> (x [B, m], activity [B, p])

(:meth:`torchsil.tracking.tracker.Tracker.step` wrapped to numpy, or ``tracker_step.onnx`` through
:class:`torchsil.runtime.OnnxTracker`). On top of it this module runs a whole sequence:

* :func:`run_sequence`: from two given poses at frames (s, s+1), forwards to the end and backwards from
  (s+1, s) to frame 0; empty frames coast on the dynamics (the step returns x̂ and zero activity there);
  track loss (total activity below ``activity_floor`` on ``patience`` consecutive non-empty frames) resets the
  state to the observation-only estimate with zero velocity;
* :func:`track_sequence`: given initial poses, or automatic initialisation (paper §6): candidate start frames
  (:func:`candidate_starts`) each start from the observation-only estimate, and the track with the highest
  :func:`track_score` (mean log total kernel activity: self-consistency, no ground truth) wins; non-finite
  scores are skipped, and a FloatingPointError says so when every candidate is non-finite.

Tracking modes (issue 10), :func:`track_modes`, the one entry point of both trackers:

* ``"single"``: :func:`track_sequence` above (one closed-loop hypothesis: it commits to one branch at each
  ambiguous side view, the front/back mirror of :mod:`torchsil.mocap.mirror`, and never comes back);
* ``"offline"`` (:func:`track_offline`): the exact second-order Viterbi path over per-frame candidates, the K
  training examples nearest in z and their mirrors, with the KDE unary and the dynamics-residual transition of
  :mod:`torchsil.runtime.hypotheses`, then refined off the candidates on the same cost
  (:func:`~torchsil.runtime.refinement.refine_path`, :data:`OFFLINE_REFINE` iterations); needs the whole sequence
  and no initial poses;
* ``"online"`` (:func:`track_online`): the fixed-lag beam search of K hypotheses, each expanded by the
  candidates and by the batched step (lag :data:`ONLINE_LAG` frames);
* ``"auto"`` (the default): offline when the model carries its training examples
  (:class:`torchsil.runtime.hypotheses.HypothesisTables`), else single. Offline is the default because it is the
  most accurate on the default data without being given initial poses (``docs/studies/tracking_study.md``: 3.8° against
  4.9° for single), and a video file or mask folder is a whole sequence anyway; online is for a live stream.

Both trackers call :func:`track_modes` (so they cannot drift apart) and both return a :class:`SequenceResult`
(numpy here; :meth:`SequenceResult.map` converts the arrays, e.g. to torch tensors for ``TrackResult``).

Example:
    >>> import numpy as np
    >>> def step(x_prev, x_prev2, z, empty):  # constant velocity, activity 1
    ...     return 2 * x_prev - x_prev2, np.ones((x_prev.shape[0], 1))
    >>> z, empty = np.zeros((5, 3)), np.zeros(5, bool)
    >>> res = run_sequence(step, z, empty, np.array([[0.0], [1.0]]), np.zeros((5, 1)), activity_dim=1,
    ...                    activity_floor=0.5, patience=2)
    >>> res.x[:, 0]
    array([0., 1., 2., 3., 4.])
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Callable, Sequence

import numpy as np

from torchsil.runtime.checks import as_array, check_int, check_param
from torchsil.runtime.hypotheses import beam_search, kde_unary, nearest_to, viterbi_second_order
from torchsil.runtime.refinement import refine_path

__all__ = ["SequenceResult", "Step", "run_sequence", "track_sequence", "candidate_starts", "track_score",
           "ACTIVITY_EPS", "MODES", "DEFAULT_HYPOTHESES", "resolve_mode", "nearest_count", "track_offline",
           "track_online", "track_modes", "path_activity", "check_masks_input"]

#: Step(x_prev [B, m], x_prev2 [B, m], z [B, d], empty [B] bool) -> (x [B, m], activity [B, p])
Step = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], "tuple[np.ndarray, np.ndarray]"]

ACTIVITY_EPS = 1e-30  # added to the total activity before the log of track_score (a silent frame scores -69)


@dataclass
class SequenceResult:
    """A tracked sequence (one definition for both trackers: numpy from the runtime, tensors from ``Tracker``).

    Attributes:
        x: [T, m] pose vectors.
        activity: [T, p] kernel activations φ_k(x̂_t, z_t) of the joint regressor (paper fig. 2).
        reinitialised: [T] bool, frames where the state was reset from the observation-only estimate.
        coasted: [T] bool, frames with an empty silhouette (dynamics only).
        start_frame: the frame tracking started from (0 with given initial poses).
    """

    x: Any
    activity: Any
    reinitialised: Any
    coasted: Any
    start_frame: int = 0

    @property
    def total_activity(self) -> Any:
        """[T]: Σ_k φ_k per frame (the track-loss signal)."""
        return self.activity.sum(-1)

    def map(self, convert: Callable[[str, Any], Any]) -> "SequenceResult":
        """A copy with every array field replaced by ``convert(name, array)`` (e.g. numpy → torch)."""
        return replace(self, **{f.name: convert(f.name, getattr(self, f.name)) for f in fields(self)
                                if f.name != "start_frame"})


def _checked(z, empty, obs_x) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    z, b = as_array(z, "z", ["T", "d"])
    T = b["T"]
    empty, _ = as_array(empty, "empty", [T], dtype=bool)
    obs_x, _ = as_array(obs_x, "obs_x", [T, "m"])
    return z, empty, obs_x, T


def run_sequence(step: Step, z, empty, init, obs_x, *, activity_dim: int, activity_floor: float, patience: int,
                 start: int = 0, reinit: bool = True) -> SequenceResult:
    """Track forwards from frames (start, start+1) given as ``init``, and backwards from (start+1, start).

    Args:
        step: the batched step (module docstring); called with B = 1. Its outputs are copied at once, so it may
            return views of buffers it reuses.
        z: ndarray[T, d] descriptors. empty: ndarray[T] bool, frames without a silhouette (they coast).
        init: ndarray[2, m], the poses of frames ``start`` and ``start + 1``; its dtype is the result's.
        obs_x: ndarray[T, m], the observation-only estimates (used on track loss).
        activity_dim: p, the width of the step's activity.
        activity_floor: total activity below which a frame counts as lost.
        patience: consecutive lost frames before a re-initialisation.
        start: the start frame, in [0, T - 2].
        reinit: re-initialise on track loss.

    Returns:
        :class:`SequenceResult` of numpy arrays (x and activity in init's dtype).
    """
    z, empty, obs_x, T = _checked(z, empty, obs_x)
    m = obs_x.shape[1]
    init, _ = as_array(init, "init", [2, m])
    start = check_int("start", start, 0, max(T - 2, 0))
    p = check_int("activity_dim", activity_dim, 0)
    patience = check_int("patience", patience, 1)
    floor = float(check_param("activity_floor", activity_floor, kind=(int, float, np.floating)))
    if not isinstance(reinit, (bool, np.bool_)):
        raise TypeError(f"The 'reinit' parameter must be a bool, got {reinit!r} instead")
    xs = np.zeros((T, m), init.dtype)
    act = np.zeros((T, p), init.dtype)
    reset = np.zeros(T, np.bool_)
    coast = empty.copy()
    empty_list = coast.tolist()
    s1 = min(start + 1, T - 1)
    xs[start], xs[s1] = init[0], init[1]
    for frames, prev, prev2 in ((range(s1 + 1, T), xs[s1], xs[start]),          # forwards
                                (range(start - 1, -1, -1), xs[start], xs[s1])):  # backwards
        lost = 0
        for t in frames:
            x, a = step(prev[None], prev2[None], z[t:t + 1], coast[t:t + 1])
            xs[t], act[t] = x[0], a[0]
            if reinit and not empty_list[t]:
                lost = lost + 1 if float(act[t].sum()) < floor else 0
                if lost >= patience:
                    xs[t] = obs_x[t]  # the observation-only estimate; zero velocity after the reset
                    reset[t] = True
                    lost = 0
            prev, prev2 = xs[t], (xs[t] if reset[t] else prev)
    return SequenceResult(x=xs, activity=act, reinitialised=reset, coasted=coast, start_frame=start)


def candidate_starts(empty, k: int) -> list[int]:
    """Up to ``k`` start frames spread evenly over the frames s with s and s+1 both non-empty.

    Raises:
        ValueError: no two consecutive non-empty frames.
    """
    empty, _ = as_array(empty, "empty", ["T"], dtype=bool)
    k = check_int("k", k, 1)
    usable = np.flatnonzero(~empty[:-1] & ~empty[1:]).tolist()
    if not usable:
        raise ValueError("'z' has no two consecutive non-empty frames: nothing to start tracking from")
    k = min(k, len(usable))
    return [usable[int(i)] for i in np.linspace(0, len(usable) - 1, k).round()]


def track_score(result: SequenceResult) -> float:
    """Self-consistency of a track, no ground truth: the mean over non-coasted frames of log(Σ_k φ_k + 1e-30),
    in float64 (how well the joint model's kernels explain the whole track); -1e30 when every frame coasted;
    NaN or ±inf when the track went non-finite."""
    seen = ~np.asarray(result.coasted, dtype=bool)
    if not seen.any():
        return -1e30
    total = np.asarray(result.total_activity, dtype=np.float64)[seen]
    return float(np.log(total + ACTIVITY_EPS).mean())


def track_sequence(step: Step, z, empty, obs_x, init: str | np.ndarray = "auto", *, activity_dim: int,
                   activity_floor: float, patience: int, auto_candidates: int, start_frame: int | None = None,
                   reinit: bool = True) -> SequenceResult:
    """A whole sequence from given initial poses or with automatic initialisation (paper §6).

    Args:
        step, z, empty, obs_x, activity_dim, activity_floor, patience, reinit: as :func:`run_sequence`.
        init: ``"auto"``, or ndarray[2, m]: the poses of frames 0 and 1 (paper: "set by hand").
        auto_candidates: with ``"auto"``, how many start frames to try (:func:`candidate_starts`).
        start_frame: with ``"auto"``, the one start frame to use instead (in [0, T - 2]).

    Returns:
        the :class:`SequenceResult`; with ``"auto"``, the track of the best :func:`track_score`.

    Raises:
        ValueError: fewer than 2 frames; a bad ``init`` or ``start_frame``; no two consecutive non-empty frames.
        FloatingPointError: every candidate start gave a non-finite score.
    """
    z, empty, obs_x, T = _checked(z, empty, obs_x)
    if T < 2:
        raise ValueError(f"'z' must hold at least 2 frames to track, got {T}")
    settings = dict(activity_dim=activity_dim, activity_floor=activity_floor, patience=patience, reinit=reinit)
    if not isinstance(init, str):
        return run_sequence(step, z, empty, init, obs_x, start=0, **settings)
    check_param("init", init, choices=["auto"])
    if start_frame is not None:
        candidates: Sequence[int] = [check_int("start_frame", start_frame, 0, T - 2)]
    else:
        candidates = candidate_starts(empty, auto_candidates)
    best, best_score = None, -math.inf
    for s in candidates:
        res = run_sequence(step, z, empty, np.stack([obs_x[s], obs_x[s + 1]]), obs_x, start=s, **settings)
        score = track_score(res)
        if math.isfinite(score) and score > best_score:
            best, best_score = res, score
    if best is None:
        raise FloatingPointError(f"every start frame tried ({list(candidates)}) gave a non-finite track score: "
                                 "the model produces NaN/inf poses on this input")
    return best


# ---------------------------------------------------------------------- tracking modes (issue 10)
#: the tracking modes: "offline" (exact second-order Viterbi over per-frame candidates), "online" (fixed-lag beam
#: search expanded by the candidates and the tracker's step), "single" (the closed-loop tracker above)
MODES = ("offline", "online", "single")
DEFAULT_HYPOTHESES = 20  # offline: training examples nearest in z per frame (+ their mirrors); online: beam width
OFFLINE_REFINE = 10      # offline: iterations of the continuous refinement of the Viterbi path (0: none)
ONLINE_NEAREST = 20      # online: training examples nearest in z offered per frame (+ their mirrors)
ONLINE_LAG = 10          # online: frames of output delay
ONLINE_SEPARATION = 1.0  # online: a kept hypothesis is ≥ this RMS (pose units) from every better one; without it
#                          the step's children (which never recombine) fill the beam with near-copies of one
#                          branch: 18.0° instead of 4.5° on the default data started on its own (K = 20 and 100)


def resolve_mode(mode: str, has_tables: bool, default_mode: str = "offline") -> str:
    """``"auto"`` → the model's ``default_mode`` (chosen by training's model selection; ``"offline"`` unless it
    chose otherwise) when the model carries its training examples, else ``"single"``; any other mode is checked
    against :data:`MODES` (and against what the model carries)."""
    check_param("mode", mode, kind=str, choices=["auto", *MODES])
    check_param("default_mode", default_mode, kind=str, choices=list(MODES))
    if mode == "auto":
        return default_mode if has_tables else "single"
    if mode != "single" and not has_tables:
        raise ValueError(f"The 'mode' parameter '{mode}' needs the model's training examples (a hypothesis model: "
                         "torchsil.learning.hypothesis_model.fit_hypothesis_model); this model has none: use "
                         "mode='single'")
    return mode


def _segments(empty: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) runs of consecutive non-empty frames."""
    out, s = [], None
    for t, e in enumerate(empty.tolist() + [True]):
        if not e and s is None:
            s = t
        elif e and s is not None:
            out.append((s, t))
            s = None
    return out


class _CandidateDescriptors:
    """A frame's candidate descriptors, gathered from the tables when read (``np.asarray``) instead of held: the
    offline path keeps one per frame, and ``2K · d`` float64 each would grow with the video."""

    def __init__(self, tables, idx: np.ndarray):
        self.tables, self.idx = tables, idx

    def __array__(self, dtype=None, copy=None):
        z = self.tables.candidates(self.idx).z
        return z if dtype is None else z.astype(dtype, copy=False)


def _frame_sets(tables, z, idx, t, obs_x, observation_candidate):
    X, Z = tables.candidates(idx[t])
    if observation_candidate:
        X = np.concatenate([X, np.asarray(obs_x[t: t + 1], np.float64)])
    return X, Z


def nearest_count(tables, k: int) -> int:
    """How many nearest training examples a frame offers for ``k`` (``hypotheses`` or ``nearest``): 2k candidates
    in both kinds of model, so that cost and meaning agree: the k nearest and their mirrors
    (``tables.mirror_candidates``), or the 2k nearest when the examples hold the rendered mirrors themselves; at most
    the number of examples."""
    n = k if tables.mirror_candidates else 2 * k
    return min(n, int(tables.z.shape[0]))


def track_offline(tables, z, empty, obs_x, init=None, *, hypotheses: int = DEFAULT_HYPOTHESES,
                  observation_candidate: bool = False, refine: int = OFFLINE_REFINE) -> tuple[np.ndarray, np.ndarray]:
    """The offline mode: per run of non-empty frames, the exact second-order Viterbi path
    (:func:`torchsil.runtime.hypotheses.viterbi_second_order`) over the K training examples nearest in z and
    their mirrors; empty frames coast on the dynamics from the path (or hold the next pose before any).

    Args:
        tables: :class:`torchsil.runtime.hypotheses.HypothesisTables`.
        z: ndarray[T, d]; empty: ndarray[T] bool; obs_x: ndarray[T, m], the observation-only estimates.
        init: optional ndarray[2, m]: frames 0 and 1 are pinned to it.
        hypotheses: K ≥ 1: 2K candidates per frame (:func:`nearest_count`: the K nearest examples and their
            mirrors, or the 2K nearest when the examples include rendered mirrors).
        observation_candidate: also offer obs_x[t] as a candidate (scored by the KDE like any other pose).
        refine: iterations of :func:`torchsil.runtime.refinement.refine_path` after the Viterbi path (the same
            cost lowered off the candidates, between them; 0: the path of candidates itself).

    Returns:
        x ndarray[T, m] float64 and source ndarray[T] int (≥ 0 candidate index, −1 the observation-only
        candidate, −2 coasted, −3 the given initial pose; with ``refine`` the pose is the refined one near that
        candidate).
    """
    z, empty, obs_x, T = _checked(z, empty, obs_x)
    m = obs_x.shape[1]
    K = nearest_count(tables, check_int("hypotheses", hypotheses, 1))
    refine = check_int("refine", refine, 0)
    pin = None
    if init is not None:
        pin, _ = as_array(init, "init", [2, m], dtype=np.float64)
    seen = ~empty
    if pin is not None:
        seen[: min(2, T)] = True
    if not seen.any():
        raise ValueError("'empty' marks every frame: no silhouette to track (give 'init' to coast from it)")
    idx = np.zeros((T, K), np.int64)
    live = np.flatnonzero(~empty)
    if live.size:
        idx[live] = nearest_to(z[live], tables.z, K)
    x = np.zeros((T, m))
    src = np.full(T, -2, np.int64)
    for s, e in _segments(~seen):
        Xs, U, cand_x, cand_z, cand_w = [], [], [], [], []  # cand_*: the KDE's support per frame (for refining)
        weights = tables.candidate_log_weights(K)
        for t in range(s, e):
            if pin is not None and t < 2:
                Xs.append(pin[t: t + 1])
                U.append(np.zeros(1))
                cand_x.append(pin[t: t + 1])
                cand_z.append(z[t: t + 1])  # unused: a pinned frame is held
                cand_w.append(np.zeros(1))
                continue
            X, Z = _frame_sets(tables, z, idx, t, obs_x, observation_candidate)
            Xk = X[: Z.shape[0]]
            Xs.append(X)
            U.append(kde_unary(z[t], X, Z, Xk, float(tables.var_z), tables.prec_x, weights))
            cand_x.append(Xk)
            cand_z.append(_CandidateDescriptors(tables, idx[t]))  # rebuilt when read: not held for every frame
            cand_w.append(weights)
        path, _ = viterbi_second_order(U, lambda t: tables.transition_costs(Xs[t - 2], Xs[t - 1], Xs[t]))
        for i, k in enumerate(path.tolist()):
            t = s + i
            x[t] = Xs[i][k]
            src[t] = -3 if (pin is not None and t < 2) else (k if k < Xs[i].shape[0] - observation_candidate else -1)
        if refine:
            free = np.arange(s, e) >= (2 if pin is not None else 0)
            x[s:e] = refine_path(tables, z[s:e], x[s:e], cand_x, cand_z, free, iterations=refine, cand_w=cand_w)
    have = seen.copy()
    for t in range(T):  # empty frames: coast forwards on the dynamics from the path
        if not have[t] and t >= 1 and have[t - 1]:
            x[t] = tables.predict(x[t - 1: t], x[t - 2: t - 1])[0] if t >= 2 and have[t - 2] else x[t - 1]
            have[t] = True
    for t in range(T - 1, -1, -1):  # before the first pose: hold the next one
        if not have[t]:
            x[t] = x[t + 1]
    return x, src


def track_online(tables, step: Step, z, empty, obs_x, init=None, *, hypotheses: int = DEFAULT_HYPOTHESES,
                 nearest: int = ONLINE_NEAREST, lag: int = ONLINE_LAG,
                 min_separation: float = ONLINE_SEPARATION) -> tuple[np.ndarray, np.ndarray]:
    """The online mode: :func:`torchsil.runtime.hypotheses.beam_search` with K = ``hypotheses`` pose histories,
    each expanded by the ``nearest`` training examples nearest in z (+ their mirrors) and by the tracker's batched
    ``step``; frame t is emitted at frame t + ``lag``; hypotheses closer than ``min_separation`` (RMS over the
    pose coordinates) to a better one are dropped. Empty frames coast on the dynamics.

    Returns:
        x ndarray[T, m] float64 and the source of each frame (:class:`~torchsil.runtime.hypotheses.BeamResult`).
    """
    z, empty, obs_x, T = _checked(z, empty, obs_x)
    m = obs_x.shape[1]
    K = check_int("hypotheses", hypotheses, 1)
    P = nearest_count(tables, check_int("nearest", nearest, 1))
    dtype = obs_x.dtype
    idx = np.zeros((T, P), np.int64)
    live = np.flatnonzero(~empty)
    if live.size:
        idx[live] = nearest_to(z[live], tables.z, P)
    sets = {}

    def frame(t):
        if t not in sets:
            sets[t] = tables.candidates(idx[t])
        return sets[t]

    def typed_step(x1, x2, zz, e):  # the step in the model's dtype, results in float64
        xs, a = step(x1.astype(dtype), x2.astype(dtype), zz.astype(dtype), e)
        return np.asarray(xs, np.float64), np.asarray(a, np.float64)

    if init is not None:
        init, _ = as_array(init, "init", [2, m], dtype=np.float64)
    weights = tables.candidate_log_weights(P)
    res = beam_search(T, lambda t: frame(t)[0],
                      lambda t, x: kde_unary(z[t], x, frame(t)[1], frame(t)[0], float(tables.var_z), tables.prec_x,
                                             weights),
                      tables.predict, np.asarray(tables.prec_d, np.float64), beam=K, lag=lag, step=typed_step,
                      z=np.asarray(z, np.float64), empty=empty, init=init, min_separation=min_separation)
    return res.x, res.source


def path_activity(step: Step, x: np.ndarray, z, empty, activity_dim: int) -> np.ndarray:
    """The joint kernels' activity along a given path: step(x_{t-1}, x_{t-2}, z_t) for every t in one batch
    (zero velocity at frames 0 and 1): [T, p] in x's dtype."""
    T = x.shape[0]
    prev = np.concatenate([x[:1], x[:-1]])
    prev2 = np.concatenate([prev[:1], prev[:-1]])
    prev2[1] = prev[1]
    if activity_dim == 0:
        return np.zeros((T, 0), x.dtype)
    _, a = step(prev, prev2, np.asarray(z, x.dtype), np.asarray(empty, bool))
    return np.array(a, dtype=x.dtype)


def check_masks_input(masks: Any, name: str = "masks") -> int:
    """The frame count T of a silhouette sequence ``[T, H, W]`` (numpy or torch: only ``.shape`` is read), the
    input of both trackers' ``track``; a ValueError naming ``name`` for anything with fewer than 2 frames or
    another number of dimensions (an empty ``masks[:0]`` included), before anything is described.

    Example:
        >>> check_masks_input(np.zeros((3, 8, 8), bool))
        3
    """
    try:
        shape = np.shape(masks)  # .shape where there is one (torch, numpy), else of the array it makes
    except (TypeError, ValueError):
        raise TypeError(f"'{name}' must be an array [T, H, W] of silhouettes, got {type(masks).__name__} "
                        f"instead") from None
    if len(shape) != 3:
        raise ValueError(f"'{name}' must have shape [T, H, W], got {list(shape)} instead")
    if shape[0] < 2:
        raise ValueError(f"'{name}' must hold at least 2 frames [T, H, W] to track, got {list(shape)} instead")
    return int(shape[0])



def track_modes(step: Step, z, empty, obs_x, init: str | np.ndarray = "auto", *, mode: str = "auto",
                hypotheses: int = DEFAULT_HYPOTHESES, tables=None, activity_dim: int, activity_floor: float,
                patience: int, auto_candidates: int, start_frame: int | None = None, reinit: bool = True,
                batch_step: Step | None = None, default_mode: str = "offline") -> SequenceResult:
    """A whole sequence in one of the :data:`MODES` (the one entry point of both trackers).

    Args:
        step: the step :func:`track_sequence` drives (B = 1; may reuse its buffers).
        z, empty, obs_x, init, activity_dim, activity_floor, patience, auto_candidates, start_frame, reinit:
            as :func:`track_sequence` (``start_frame`` and ``reinit`` concern ``"single"`` only).
        mode: ``"auto"`` (:func:`resolve_mode`), ``"offline"``, ``"online"`` or ``"single"``.
        hypotheses: K ≥ 1 (offline: nearest examples per frame; online: beam width).
        tables: the model's :class:`torchsil.runtime.hypotheses.HypothesisTables` (None: ``"single"`` only).
        batch_step: the step for any batch B (default ``step``), used by ``"online"`` and for the activity.
        default_mode: what ``mode="auto"`` means when ``tables`` is given (the model's
            ``TrackerConfig.default_mode``).

    Returns:
        :class:`SequenceResult` (x in obs_x's dtype); in the multiple-hypothesis modes ``reinitialised`` is all
        False, ``coasted`` = empty, ``start_frame`` 0 and ``activity`` the joint kernels' along the path.
    """
    mode = resolve_mode(mode, tables is not None, default_mode)
    K = check_int("hypotheses", hypotheses, 1)
    if mode == "single":
        return track_sequence(step, z, empty, obs_x, init, activity_dim=activity_dim, activity_floor=activity_floor,
                              patience=patience, auto_candidates=auto_candidates, start_frame=start_frame,
                              reinit=reinit)
    if start_frame is not None:
        raise ValueError(f"The 'start_frame' parameter applies to mode 'single' only, got {start_frame!r} with "
                         f"mode '{mode}' (the {mode} mode has no start frame: leave it None)")
    z, empty, obs_x, T = _checked(z, empty, obs_x)
    if T < 2:
        raise ValueError(f"'z' must hold at least 2 frames to track, got {T}")
    if isinstance(init, str):
        check_param("init", init, choices=["auto"])
        init = None
    if mode == "offline":
        K = check_int("hypotheses", K, 1, tables.z.shape[0])
        x, _ = track_offline(tables, z, empty, obs_x, init, hypotheses=K)
    else:
        x, _ = track_online(tables, batch_step or step, z, empty, obs_x, init, hypotheses=K)
    x = x.astype(obs_x.dtype)
    act = path_activity(batch_step or step, x, z, empty, activity_dim)
    return SequenceResult(x=x, activity=act, reinitialised=np.zeros(T, np.bool_), coasted=empty.copy(),
                          start_frame=0)
