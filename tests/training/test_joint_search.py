"""The joint hyperparameter search, on the stage chain of the shared tiny config."""
from __future__ import annotations

import math

import pytest

from torchsil.training.joint_search import TrialResult


def test_joint_search(chain):
    cfg, problem, search = chain["config"], chain["problem"], chain["search"]
    assert search.params == {"beta_x_scale": cfg.beta_x_scales[0], "heading_weight": cfg.heading_weights[0],
                             "beta_z_scale": cfg.beta_z_scales[0], "nu": cfg.nus[0], "C": cfg.dampings[0]}
    assert len(search.cv_rows) == 1  # one value per grid: every sweep revisits the same setting
    assert search.val_error == pytest.approx(problem.validate(search.regressor))


def test_the_search_scores_fits_on_the_selection_split(chain):
    """The search scores fits on the selection split; the chosen setting is refitted on everything."""
    problem, search = chain["problem"], chain["search"]
    err, errs = problem.selection_error(search.cv_regressor)
    assert err == pytest.approx(search.selection_error) and errs == pytest.approx(search.window_errors)
    assert search.cv_rows[0]["selection_error_deg"] == pytest.approx(search.selection_error, abs=1e-4)
    assert problem.cv_pairs[0].shape[0] < problem.base_pairs[0].shape[0]


def test_trial_result_is_named():
    failed = TrialResult(math.inf, None, {}, [math.inf])
    error, regressor, info, window_errors = failed
    assert failed.error == error == math.inf and failed.regressor is regressor is None
    assert failed.info == info == {} and failed.window_errors == window_errors
