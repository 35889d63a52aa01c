"""The closed-loop refits and the track-loss floor, on the stage chain of the shared tiny config."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.training.closed_loop_refits import refit_closed_loop


def test_refits(chain):
    cfg, search, refits = chain["config"], chain["search"], chain["refits_run"]
    n = len(refits.rows) - 1  # rounds run: up to the first refit that is not kept
    assert 1 <= n <= cfg.closed_loop_rounds and [r["round"] for r in refits.rows] == list(range(n + 1))
    assert all(r["kept"] for r in refits.rows[:-1]) and (n == cfg.closed_loop_rounds or not refits.rows[-1]["kept"])
    assert refits.val_error <= search.val_error  # a refit is kept only when it validates better
    assert refits.val_error == pytest.approx(min(r["val_error_deg"] for r in refits.rows), abs=1e-4)
    assert refits.activity_floor >= 0 and math.isfinite(refits.activity_floor)


def test_refits_skipped(chain):
    """With ``skip`` no round runs: the search's regressor, a row that says why, the floor measured on it."""
    problem, search = chain["problem"], chain["search"]
    skipped = refit_closed_loop(problem, search, skip="the selection ships observation_only")
    assert skipped.regressor is search.regressor and skipped.val_error == search.val_error
    assert skipped.rows[1] == {"round": 1, "skipped": "the selection ships observation_only"}
    act = problem.make_tracker(search.regressor).track_observations(
        chain["features"].z_val, init=chain["features"].x_val[:2], reinit=False).total_activity
    assert skipped.activity_floor == pytest.approx(float(torch.quantile(act.double(), 0.01)) * 1e-3)
    with pytest.raises(TypeError, match="skip"):
        refit_closed_loop(problem, search, skip=3)
