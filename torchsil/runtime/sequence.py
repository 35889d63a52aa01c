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

Both trackers call :func:`track_sequence` (so they cannot drift apart) and both return a :class:`SequenceResult`
(numpy here; :meth:`SequenceResult.map` converts the arrays, e.g. to torch tensors for ``TrackResult``).
The loop advances B = 1 state per frame; a multiple-hypothesis tracker can drive the same batched step with K
states per frame and reuse :class:`SequenceResult`, :func:`candidate_starts` and :func:`track_score`.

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

__all__ = ["SequenceResult", "Step", "run_sequence", "track_sequence", "candidate_starts", "track_score",
           "ACTIVITY_EPS"]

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
