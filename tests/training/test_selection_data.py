"""The selection data: the held-out frames of every training motion, the validation windows, the training runs.

Uses the stage chain (tests/training/conftest.py: ``chain``) on the shared tiny config.
"""
from __future__ import annotations

import pytest
import torch

from torchsil.training.selection_data import mask_runs, selection_split, training_runs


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
    split = selection_split(cfg, chain["features"])
    assert {w.group for w in split.windows} == {"val"} and bool(split.fit_rows.all())
    assert split.method == "validation windows only"


def test_training_runs_cut_at_the_left_out_rows(chain):
    import torch
    f = chain["features"]
    runs = training_runs(f)
    assert len(runs) == len(f.xs_train) and all(a is b for a, b in zip(runs, f.xs_train))
    n = sum(int(s.shape[0]) for s in f.xs_train)
    rows = torch.ones(n, dtype=torch.bool)
    first = int(f.xs_train[0].shape[0])
    rows[3:5] = False  # a gap in the first sequence
    rows[first - 1] = False  # its last frame
    runs = training_runs(f, rows)
    assert [int(r.shape[0]) for r in runs[:2]] == [3, first - 6]
    assert torch.equal(runs[1], f.xs_train[0][5:first - 1])
    assert sum(int(r.shape[0]) for r in runs) == int(rows.sum())
    with pytest.raises(ValueError, match="'rows'"):
        training_runs(f, rows[:-1])


def test_mask_runs_against_a_loop():
    g = torch.Generator().manual_seed(0)
    for n in range(0, 12):
        mask = (torch.rand(n, generator=g) > 0.5).tolist()
        runs = mask_runs(mask)
        assert [t for a, e in runs for t in range(a, e)] == [t for t, m in enumerate(mask) if m]
        assert all(e == n or not mask[e] for _, e in runs) and all(a == 0 or not mask[a - 1] for a, _ in runs)
