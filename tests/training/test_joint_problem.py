"""The joint problem: kernel widths per pose dimension, the trackers it makes, the named selection score."""
from __future__ import annotations

import pytest
import torch


def test_beta_x_and_trackers(chain):
    problem, search = chain["problem"], chain["search"]
    bx = problem.beta_x(search.params)
    assert bx.shape == (chain["data"].codec.dim,)
    torch.testing.assert_close(bx[:2], bx[2:3].expand(2) * search.params["heading_weight"])
    assert problem.make_tracker(search.regressor).config.activity_floor == 1e-6  # floor only after the refits
    assert chain["joint_tracker"].config.activity_floor == chain["refits"].activity_floor


def test_activity_floor_and_selection_score(chain):
    problem, search, f = chain["problem"], chain["search"], chain["features"]
    act = problem.make_tracker(search.regressor).track_observations(f.z_val, init=f.x_val[:2],
                                                                    reinit=False).total_activity
    assert problem.activity_floor(search.regressor) == float(torch.quantile(act.double(), 0.01)) * 1e-3
    score = problem.selection_error(search.cv_regressor)
    assert score.error == pytest.approx(search.selection_error) and score.window_errors == score[1]
    assert len(score.window_errors) == len(problem.selection.windows)
