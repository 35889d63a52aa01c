"""The model-selection stage: the selection split, the shipping rule, and the fallback when the joint model loses.

Uses the stage chain of test_stages.py (the shared tiny config); the losing joint model is forced by a setting
that prunes every relevance vector (ν huge, C = 0: x = 0 whatever the silhouette).
"""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.mocap.pose import angle_error
from torchsil.training import selection as S


def test_split_holds_out_the_end_of_every_cycle_in_every_view(chain):
    cfg, f, split = chain["config"], chain["features"], chain["split"]
    V = cfg.views
    assert split.fit_rows.shape == (f.x_train.shape[0],) and split.fit_rows.dtype == torch.bool
    # a slow reference of the mask: frame by frame, every view of a motion alike (a motion is one group)
    ref, n_windows = [], 0
    for i, spec in enumerate(cfg.train):
        repeats = int(spec.split(":x")[1]) if ":x" in spec else 1
        T = len(f.xs_train[i * V])
        period = T / repeats
        held = [(t - period * int(t // period)) / period >= 1 - cfg.holdout_fraction - 1e-9 for t in range(T)]
        runs = sum(1 for t in range(T) if held[t] and (t == 0 or not held[t - 1])
                   and sum(held[t:t + 3]) == 3)  # held-out stretches of >= 3 frames (tiny: one per cycle)
        n_windows += runs * min(V, cfg.holdout_views)
        ref += [torch.tensor([not h for h in held])] * V
    groups = cfg.appearance_copies + int(cfg.keep_plain)  # appearance groups: the same frames held out in each
    assert torch.equal(split.fit_rows, torch.cat(ref * groups))
    assert 0 < int((~split.fit_rows).sum()) < len(split.fit_rows)
    hold = [w for w in split.windows if w.group == "holdout"]
    assert len(hold) == n_windows > 0
    assert sum(len(x) for x in split.fit_xs) <= int(split.fit_rows.sum())
    fit = f.x_train[split.fit_rows]
    for w in hold:  # no held-out pose is among the fit rows (not even a repeat of it in another cycle or view)
        assert torch.cdist(w.x.double(), fit.double()).min() > 0


def test_split_without_holdout_is_the_validation_windows(chain):
    import dataclasses
    cfg = dataclasses.replace(chain["config"], holdout_fraction=0.0)
    split = S.selection_split(cfg, chain["features"])
    assert {w.group for w in split.windows} == {"val"} and bool(split.fit_rows.all())
    assert split.method == "validation windows only"


def test_as_joint_form_checks_its_argument(chain):
    with pytest.raises(ValueError, match="'regressor'"):
        S.as_joint_form(chain["search"].regressor)  # a joint regressor already


def test_decide_shipped():
    assert S.decide_shipped({"joint": 5.0, "observation_only": 6.0, "knn": 7.0})[0] == "joint"
    shipped, verdict = S.decide_shipped({"joint": 6.5, "observation_only": 6.0, "knn": 7.0})
    assert shipped == "observation_only" and "FALLBACK" in verdict and "WARNING" not in verdict
    shipped, verdict = S.decide_shipped({"joint": 5.5, "observation_only": 6.0, "mlp": 5.0})
    assert shipped == "observation_only" and "peer mlp" in verdict and "WARNING" in verdict
    assert S.decide_shipped({"joint": math.inf, "observation_only": 9.0})[0] == "observation_only"
    with pytest.raises(ValueError, match="'errors'"):
        S.decide_shipped({"joint": 1.0})


def test_a_losing_joint_model_is_not_shipped(chain):
    problem, search, f = chain["problem"], chain["search"], chain["features"]
    bad = dict(search.params, nu=1e15, C=0.0)  # every relevance vector pruned: x = 0
    cv_bad, _ = problem.fit(bad, None, cv=True)
    err, errs = problem.selection_error(cv_bad)
    forced = S.JointSearch(params=bad, regressor=cv_bad, info={}, val_error=problem.validate(cv_bad),
                           cv_rows=[], cv_regressor=cv_bad, selection_error=err, window_errors=errs)
    sel = S.select_model(problem, forced, chain["obs_split"], chain["peers_split"].peers)
    assert sel.errors["joint"] > sel.errors["observation_only"], sel.errors
    assert sel.shipped == "observation_only" and "FALLBACK" in sel.verdict
    joint_tracker = problem.make_tracker(cv_bad)
    tracker = S.shipped_tracker(problem, sel, joint_tracker)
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


def test_training_runs_cut_at_the_left_out_rows(chain):
    import torch
    f = chain["features"]
    runs = S.training_runs(f)
    assert len(runs) == len(f.xs_train) and all(a is b for a, b in zip(runs, f.xs_train))
    n = sum(int(s.shape[0]) for s in f.xs_train)
    rows = torch.ones(n, dtype=torch.bool)
    first = int(f.xs_train[0].shape[0])
    rows[3:5] = False  # a gap in the first sequence
    rows[first - 1] = False  # its last frame
    runs = S.training_runs(f, rows)
    assert [int(r.shape[0]) for r in runs[:2]] == [3, first - 6]
    assert torch.equal(runs[1], f.xs_train[0][5:first - 1])
    assert sum(int(r.shape[0]) for r in runs) == int(rows.sum())
    with pytest.raises(ValueError, match="'rows'"):
        S.training_runs(f, rows[:-1])


def test_the_hypothesis_stage_floors_pi_d_with_the_training_motion(chain):
    """The stage passes the training sequences: π_d never exceeds the inverse of the dynamics' own residual
    variance on them, and the copy penalty is one of the calibration's values."""
    import numpy as np
    from torchsil.runtime.hypotheses import COPY_PENALTIES, dynamics_residual_var
    hm = chain["hypothesis_model"]
    tables = hm.tables(chain["dynamics"].dynamics)
    var = dynamics_residual_var([s.double().numpy() for s in chain["features"].xs_train], tables.predict)
    assert np.all(hm.prec_d.numpy() <= 1.0 / var * (1 + 1e-9))
    assert float(hm.copy_penalty) in COPY_PENALTIES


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
    choice, errors = S.choose_copy_penalty(tracker, windows, 4)
    assert choice["validation_likelihood"] == 5.0 and set(choice["scores"]) == {"5", "0"}
    assert choice["chosen"] in (5.0, 0.0) and float(model.copy_penalty) == choice["chosen"]
    best = min(choice["scores"].values())
    assert choice["scores"][f"{choice['chosen']:g}"] == best
    assert S.selection_score(windows, errors) == pytest.approx(best, abs=1e-4)
    model.copy_penalty.fill_(0.0)  # nothing to check: the likelihood's own δ = 0, which is what ships
    assert S.choose_copy_penalty(tracker, windows, 4)[0] == {"validation_likelihood": 0.0, "scores": {}, "chosen": 0.0}
    model.mirror_candidates.fill_(False)  # no copies: no penalty to choose
    assert S.choose_copy_penalty(tracker, windows, 4)[0] == {}
    made = dataclasses.asdict(chain["selection"])["copy_penalty"]  # what select_model recorded
    assert made == {} or set(made) == {"validation_likelihood", "scores", "chosen"}
