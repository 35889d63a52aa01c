"""The shipping decision on the selection data: the shipping rule, the fallback when the joint model loses, the
copied mirrors' penalty.

Uses the stage chain (tests/training/conftest.py: ``chain``) on the shared tiny config; the losing joint model is
forced by a setting that prunes every relevance vector (ν huge, C = 0: x = 0 whatever the silhouette).
"""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.mocap.pose import angle_error
from torchsil.training.joint_search import JointSearch
from torchsil.training.selection_data import selection_score
from torchsil.training.shipping import (as_joint_form, choose_copy_penalty, decide_default_mode, decide_shipped,
                                       select_model, shipped_tracker)


def test_as_joint_form_checks_its_argument(chain):
    with pytest.raises(ValueError, match="'regressor'"):
        as_joint_form(chain["search"].regressor)  # a joint regressor already


def test_decide_shipped():
    assert decide_shipped({"joint": 5.0, "observation_only": 6.0, "knn": 7.0})[0] == "joint"
    shipped, verdict = decide_shipped({"joint": 6.5, "observation_only": 6.0, "knn": 7.0})
    assert shipped == "observation_only" and "FALLBACK" in verdict and "WARNING" not in verdict
    shipped, verdict = decide_shipped({"joint": 5.5, "observation_only": 6.0, "mlp": 5.0})
    assert shipped == "observation_only" and "peer mlp" in verdict and "WARNING" in verdict
    assert decide_shipped({"joint": math.inf, "observation_only": 9.0})[0] == "observation_only"
    with pytest.raises(ValueError, match="'errors'"):
        decide_shipped({"joint": 1.0})


def test_decisions_are_named():
    shipped = decide_shipped({"joint": 5.0, "observation_only": 6.0})
    assert shipped.choice == shipped[0] == "joint" and shipped.verdict.startswith("shipped joint")
    mode = decide_default_mode({"joint": 5.0, "observation_only": 6.0, "offline": 4.0}, shipped.choice)
    assert mode.choice == "offline" and mode.verdict.startswith("default mode offline")


def test_a_losing_joint_model_is_not_shipped(chain):
    problem, search, f = chain["problem"], chain["search"], chain["features"]
    bad = dict(search.params, nu=1e15, C=0.0)  # every relevance vector pruned: x = 0
    cv_bad, _ = problem.fit(bad, None, cv=True)
    err, errs = problem.selection_error(cv_bad)
    forced = JointSearch(params=bad, regressor=cv_bad, info={}, val_error=problem.validate(cv_bad),
                         cv_rows=[], cv_regressor=cv_bad, selection_error=err, window_errors=errs)
    sel = select_model(problem, forced, chain["obs_split"], chain["peers_split"].peers)
    assert sel.errors["joint"] > sel.errors["observation_only"], sel.errors
    assert sel.shipped == "observation_only" and "FALLBACK" in sel.verdict
    joint_tracker = problem.make_tracker(cv_bad)
    tracker = shipped_tracker(problem, sel, joint_tracker)
    assert tracker is not joint_tracker and tracker.observation_regressor is problem.observation_regressor
    reg, obs_reg = tracker.regressor, problem.observation_regressor
    assert not reg.observation_only and float(reg.beta_x.abs().max()) == 0 and not bool(reg.C.any())
    x_hat = torch.randn(5, f.x_test.shape[1], generator=torch.Generator().manual_seed(0)).to(f.x_test)
    for a, b in zip(reg(x_hat, f.z_test[:5]), obs_reg(x_hat, f.z_test[:5])):
        assert torch.equal(a, b)  # K_x = exp(-0) = 1 and C x_hat = 0 exactly: the same regressor in joint form
    # the shipped fallback tracks exactly as observation-only (heading pair rescaled to its circle: same angle)
    res = tracker.track_observations(f.z_test, init=f.x_test[:2], reinit=True)
    obs = problem.observation_regressor(f.x_test.new_zeros(f.x_test.shape), f.z_test)[0]
    assert angle_error(res.x[2:], obs[2:]) < 1e-3
    assert angle_error(res.x[2:], f.x_test[2:]) == pytest.approx(angle_error(obs[2:], f.x_test[2:]), abs=1e-3)


def test_the_copy_penalty_is_checked_on_the_selection_data(chain):
    """choose_copy_penalty keeps the validation likelihood's δ only when its offline selection score beats δ = 0,
    leaves the winner in the model, and returns the winner's window errors."""
    import dataclasses

    from torchsil.learning.hypothesis_model import HypothesisModel

    problem, search = chain["problem"], chain["search"]
    windows = problem.selection.windows
    split_model = chain["hypothesis_split"]
    model = HypothesisModel.from_state_dict(split_model.state_dict())
    model.copy_penalty.fill_(5.0)
    tracker = problem.make_tracker(search.cv_regressor)
    tracker.hypothesis_model = model
    choice, errors = choose_copy_penalty(tracker, windows, 4)
    assert choice["validation_likelihood"] == 5.0 and set(choice["scores"]) == {"5", "0"}
    assert choice["chosen"] in (5.0, 0.0) and float(model.copy_penalty) == choice["chosen"]
    best = min(choice["scores"].values())
    assert choice["scores"][f"{choice['chosen']:g}"] == best
    assert selection_score(windows, errors) == pytest.approx(best, abs=1e-4)
    model.copy_penalty.fill_(0.0)  # nothing to check: the likelihood's own δ = 0, which is what ships
    assert choose_copy_penalty(tracker, windows, 4)[0] == {"validation_likelihood": 0.0, "scores": {}, "chosen": 0.0}
    model.mirror_candidates.fill_(False)  # no copies: no penalty to choose
    assert choose_copy_penalty(tracker, windows, 4)[0] == {}
    made = dataclasses.asdict(chain["selection"])["copy_penalty"]  # what select_model recorded
    assert made == {} or set(made) == {"validation_likelihood", "scores", "chosen"}
