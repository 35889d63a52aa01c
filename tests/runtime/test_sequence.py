"""The shared sequence loop (torchsil.runtime.sequence): against a plain loop reference on a toy step, its
automatic initialisation (non-finite scores skipped), and torch-vs-ONNX parity of the one loop over both steps."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchsil.runtime.sequence import (SequenceResult, candidate_starts, run_sequence, track_score,
                                       track_sequence)

T, M, P = 24, 3, 2


class ToyStep:
    """Constant velocity; activity 1 inside |x| < limit, 0 outside; empty rows coast (x̂, activity 0)."""

    def __init__(self, limit=50.0, nan_from=None):
        self.limit, self.nan_from, self.calls = limit, nan_from, 0

    def __call__(self, x_prev, x_prev2, z, empty):
        assert x_prev.shape == (1, M) and z.shape == (1, 4) and empty.shape == (1,) and empty.dtype == bool
        self.calls += 1
        x = 2.0 * x_prev - x_prev2 + 0.1 * z[:, :M]
        a = np.repeat((np.abs(x).max(1, keepdims=True) < self.limit).astype(x.dtype), P, 1) * 0.5
        if self.nan_from is not None and np.abs(x_prev).max() > self.nan_from:
            x, a = x * np.nan, a * np.nan  # the model "went NaN": poses and activity
        x = np.where(empty[:, None], 2.0 * x_prev - x_prev2, x)
        return x, np.where(empty[:, None], 0.0, a)


def _reference(step, z, empty, init, obs_x, start, floor, patience, reinit):
    """The loop written out frame by frame, one direction after the other."""
    xs = np.zeros((T, M))
    act = np.zeros((T, P))
    reset = np.zeros(T, bool)
    xs[start], xs[start + 1] = init
    for order, (p1, p2) in ((list(range(start + 2, T)), (start + 1, start)),
                            (list(range(start - 1, -1, -1)), (start, start + 1))):
        prev, prev2, lost = xs[p1].copy(), xs[p2].copy(), 0
        for t in order:
            x, a = step(prev[None], prev2[None], z[t][None], empty[t][None])
            x, a = x[0].copy(), a[0]
            if reinit and not empty[t]:
                lost = lost + 1 if a.sum() < floor else 0
                if lost >= patience:
                    x, reset[t], lost = obs_x[t].copy(), True, 0
                    prev = x  # zero velocity
            xs[t], act[t] = x, a
            prev, prev2 = x, prev
    return xs, act, reset


def _data(seed=0):
    g = np.random.default_rng(seed)
    z = g.normal(0, 1, (T, 4))
    empty = np.zeros(T, bool)
    empty[[5, 6, 15]] = True
    obs_x = g.normal(0, 1, (T, M))
    return z, empty, obs_x


@pytest.mark.parametrize("start", [0, 7, T - 2])
@pytest.mark.parametrize("reinit", [True, False])
def test_run_sequence_matches_loop_reference(start, reinit):
    z, empty, obs_x = _data()
    init = np.array([[0.0, 1.0, -1.0], [20.0, 21.0, 19.0]])  # fast: leaves |x| < 50 within 3 frames either way
    res = run_sequence(ToyStep(), z, empty, init, obs_x, start=start, activity_dim=P, activity_floor=0.5,
                       patience=2, reinit=reinit)
    xs, act, reset = _reference(ToyStep(), z, empty, init, obs_x, start, 0.5, 2, reinit)
    assert isinstance(res, SequenceResult) and res.start_frame == start
    assert np.array_equal(res.x, xs) and np.array_equal(res.activity, act)
    assert np.array_equal(res.reinitialised, reset) and np.array_equal(res.coasted, empty)
    assert reset.any() == reinit  # the fast init is lost, then reset to the observation estimate
    assert not (reset & empty).any()  # coasted frames never count as lost


def test_run_sequence_keeps_the_dtype():
    z, empty, obs_x = _data()
    init = np.zeros((2, M), np.float32)
    res = run_sequence(ToyStep(), z.astype(np.float32), empty, init, obs_x.astype(np.float32), activity_dim=P,
                       activity_floor=0.5, patience=2)
    assert res.x.dtype == np.float32 and res.activity.dtype == np.float32
    t = res.map(lambda name, a: torch.from_numpy(a))
    assert isinstance(t.x, torch.Tensor) and t.start_frame == res.start_frame
    assert torch.equal(t.total_activity, torch.from_numpy(res.total_activity))


def test_auto_init_picks_the_best_score_and_skips_non_finite():
    z, empty, obs_x = _data()
    obs_x[:12] += 100.0  # starts in the first half are far away: low activity until re-initialised
    starts = candidate_starts(empty, 4)
    assert len(starts) == 4 and all(not empty[s] and not empty[s + 1] for s in starts)
    settings = dict(activity_dim=P, activity_floor=0.5, patience=3, auto_candidates=4)
    best = track_sequence(ToyStep(), z, empty, obs_x, "auto", **settings)
    scores = {s: track_score(run_sequence(ToyStep(), z, empty, obs_x[[s, s + 1]], obs_x, start=s,
                                          activity_dim=P, activity_floor=0.5, patience=3)) for s in starts}
    assert best.start_frame == max(scores, key=scores.get) and np.isfinite(track_score(best))
    # a step that goes NaN from far states: those candidates score NaN and are skipped (the torch behaviour)
    nan = track_sequence(ToyStep(nan_from=60.0), z, empty, obs_x, "auto", **settings)
    assert nan.start_frame >= 12 and np.isfinite(nan.x).all()
    with pytest.raises(FloatingPointError, match="non-finite track score"):
        track_sequence(ToyStep(nan_from=-1.0), z, empty, obs_x, "auto", **settings)
    one = track_sequence(ToyStep(), z, empty, obs_x, "auto", start_frame=3, **settings)
    assert one.start_frame == 3 and np.array_equal(one.x[3:5], obs_x[3:5])


def test_exceptions():
    z, empty, obs_x = _data()
    settings = dict(activity_dim=P, activity_floor=0.5, patience=2)
    with pytest.raises(ValueError, match="'init' must have shape"):
        run_sequence(ToyStep(), z, empty, np.zeros((3, M)), obs_x, **settings)
    with pytest.raises(ValueError, match="'obs_x' must have shape"):
        run_sequence(ToyStep(), z, empty, np.zeros((2, M)), obs_x[:-1], **settings)
    with pytest.raises(ValueError, match="'start' parameter"):
        run_sequence(ToyStep(), z, empty, np.zeros((2, M)), obs_x, start=T - 1, **settings)
    with pytest.raises(ValueError, match="'patience' parameter"):
        run_sequence(ToyStep(), z, empty, np.zeros((2, M)), obs_x, activity_dim=P, activity_floor=0.5, patience=0)
    with pytest.raises(TypeError, match="'reinit' parameter"):
        run_sequence(ToyStep(), z, empty, np.zeros((2, M)), obs_x, reinit="yes", **settings)
    with pytest.raises(ValueError, match="'init' parameter must be one of"):
        track_sequence(ToyStep(), z, empty, obs_x, "first", auto_candidates=2, **settings)
    with pytest.raises(ValueError, match="at least 2 frames"):
        track_sequence(ToyStep(), z[:1], empty[:1], obs_x[:1], "auto", auto_candidates=2, **settings)
    with pytest.raises(ValueError, match="no two consecutive non-empty"):
        candidate_starts(np.array([True, False, True, False]), 3)


# ---------------------------------------------------------------------- the one loop over torch and ONNX steps
def test_shared_loop_torch_and_onnx_steps_agree(onnx_tracker, tracker, observations, scene):
    """Both steps through track_sequence, with forced track loss (re-initialisation) and automatic initialisation:
    the same flags and start frames, the same poses to float32 rounding; each tracker's own method is that loop."""
    z, empty = (t.numpy() for t in observations)
    obs_x = onnx_tracker.observe(z)[0]
    cfg = tracker.config
    settings = dict(activity_dim=tracker.regressor.num_relevance, activity_floor=cfg.activity_floor,
                    patience=cfg.patience, auto_candidates=cfg.auto_candidates)
    torch_step = tracker._numpy_step(torch.device("cpu"))
    onnx_step = onnx_tracker.step
    far = np.full((2, tracker.pose_dim), 400.0, np.float32)
    for init in (far, "auto"):
        a = track_sequence(torch_step, z, empty, obs_x, init, **settings)
        b = track_sequence(onnx_step, z, empty, obs_x, init, **settings)
        assert a.start_frame == b.start_frame
        assert np.array_equal(a.reinitialised, b.reinitialised) and np.array_equal(a.coasted, b.coasted)
        assert np.abs(a.x - b.x).max() < 1e-2 and np.abs(a.activity - b.activity).max() < 1e-4
        with torch.no_grad():
            own = tracker.track_observations(*observations, init if isinstance(init, str) else torch.from_numpy(init))
        assert own.start_frame == a.start_frame and torch.equal(own.reinitialised, torch.from_numpy(a.reinitialised))
        assert np.abs(own.x.numpy() - a.x).max() < 1e-4  # own obs_x from torch, here from ONNX: rounding apart
        mine = onnx_tracker.track_observations(z, empty, init)
        assert np.array_equal(mine.x, b.x) and np.array_equal(mine.reinitialised, b.reinitialised)
    assert track_sequence(torch_step, z, empty, obs_x, far, **settings).reinitialised.any()
