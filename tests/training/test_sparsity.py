"""The sparsity rule of the searches: the sparsest setting within tolerance of the best, per form and across."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.training.sparsity import sparsest_over_forms, sparsest_within


def test_sparsest_within_prefers_the_largest_key_within_tolerance():
    trials = [(10.0, 1, "a"), (10.4, 3, "b"), (10.6, 5, "c"), (math.inf, 9, "d")]
    assert sparsest_within(trials, 0.05)[2] == "b"
    assert sparsest_within(trials, 0.0)[2] == "a"
    assert sparsest_within(trials, 1.0)[2] == "c"
    with pytest.raises(FloatingPointError):
        sparsest_within([(math.inf, 1, "x")], 0.05)


def _form_trials(errors_kept: list[tuple[float, float, int]], tag: str) -> list[tuple]:
    return [(e, nu, f"{tag}@{nu:g}", {"n_relevance": k}) for e, nu, k in errors_kept]


def test_sparsest_over_forms_against_a_brute_force_reading():
    """The two-stage rule against its statement, checked by brute force on random curves; and the two cases it
    is for: the default data's curves (the linear form's pick is sparser and validates within 5 % of the other
    pick: it wins) and a small set validated on another motion (the linear form validates 13 % worse: it loses)."""
    default = {False: _form_trials([(6.63, 3e2, 1000), (6.77, 1e4, 535), (6.95, 2e4, 343), (7.09, 3e4, 227)], "k"),
               True: _form_trials([(6.64, 3e2, 1000), (6.80, 2e4, 283), (6.97, 2.5e4, 231), (7.06, 3e4, 192)], "kl")}
    assert sparsest_over_forms(default, 0.05)[2] == "kl@25000"
    small = {False: _form_trials([(12.36, 3e3, 120)], "k"), True: _form_trials([(13.97, 3e3, 95)], "kl")}
    assert sparsest_over_forms(small, 0.05)[2] == "k@3000"
    g = torch.Generator().manual_seed(0)
    for _ in range(200):
        forms = {}
        for tag in ("a", "b", "c")[: int(torch.randint(1, 4, (1,), generator=g))]:
            n = int(torch.randint(1, 6, (1,), generator=g))
            errs = (5 + torch.rand(n, generator=g)).tolist()
            kept = torch.randint(1, 1000, (n,), generator=g).tolist()
            forms[tag] = _form_trials([(e, float(i), k) for i, (e, k) in enumerate(zip(errs, kept))], tag)
        picks = []
        for t in forms.values():  # stage 1, as stated: the largest ν within 5 % of the form's best
            best = min(e for e, *_ in t)
            picks.append(max((x for x in t if x[0] <= 1.05 * best), key=lambda x: x[1]))
        best = min(p[0] for p in picks)  # stage 2: the fewest vectors within 5 % of the best pick
        fewest = min(p[3]["n_relevance"] for p in picks if p[0] <= 1.05 * best)
        got = sparsest_over_forms(forms, 0.05)
        assert got in picks and got[0] <= 1.05 * best and got[3]["n_relevance"] == fewest
    with pytest.raises(FloatingPointError):
        sparsest_over_forms({False: _form_trials([(math.inf, 1.0, 3)], "k")}, 0.05)
