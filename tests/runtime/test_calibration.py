"""The scores' calibration (torchsil.runtime.calibration) against loops: the validation log-likelihood of the copy
penalty δ, its choice on two problems built to need opposite answers and without copies, the dynamics residual and
the π_d floor it sets in calibrate_scores. (_mirror_problem is shared with test_hypotheses and test_refinement.)"""
from __future__ import annotations

import math

import numpy as np
import pytest

from torchsil.runtime.calibration import (COPY_PENALTIES, calibrate_copy_penalty, calibrate_scores,
                                          copy_log_likelihood, dynamics_residual_var)
from torchsil.runtime.hypotheses import HypothesisTables, nearest_examples, squared_distances


def _mirror_problem(copies_wrong: bool, seed: int = 0):
    """Poses x = (h, a): h a branch coordinate the mirror flips (perm identity, sign (-1, 1)), a free coordinate;
    the descriptor sees a and, weakly, h. ``copies_wrong``: the examples hold both branches (h = ±1) with their own
    descriptors, and the truth is a rendered pose, so a copy (−h with the +h descriptor) is a wrong vote.
    Otherwise the examples hold only h = +1, the truth has h = −1 half of the time, and only copies explain it."""
    r = np.random.default_rng(seed)
    N, T = 400, 60
    a = r.uniform(-1, 1, N)
    h = r.choice([-1.0, 1.0], N) if copies_wrong else np.ones(N)
    x = np.stack([h, a], 1)

    def describe(x):
        return np.stack([x[:, 1], 0.05 * x[:, 0], np.cos(3 * x[:, 1])], 1)
    at, ht = r.uniform(-1, 1, T), r.choice([-1.0, 1.0], T)
    xv = np.stack([ht, at], 1)
    zv = describe(np.stack([ht if copies_wrong else np.ones(T), at], 1)) + 0.01 * r.standard_normal((T, 3))
    tables = HypothesisTables(z=describe(x).astype(np.float32), x=x.astype(np.float32), perm=np.arange(2),
                              sign=np.array([-1.0, 1.0]), var_z=1e-3, prec_x=np.array([10.0, 100.0]),
                              prec_d=np.ones(2), A=np.zeros((2, 2)), B=np.zeros((2, 2)))
    return tables, zv, xv


def test_copy_log_likelihood_matches_loop():
    tables, zv, xv = _mirror_problem(copies_wrong=True)
    pens = (0.0, 1.5, 7.0)
    got = copy_log_likelihood(zv[:8], xv[:8], tables, pens, nearest=5)
    idx = nearest_examples(squared_distances(zv[:8], tables.z), 5)
    for g, dl in enumerate(pens):
        total = 0.0
        for t in range(8):
            num = den = 0.0
            for j, n in enumerate(list(idx[t]) * 2):  # the examples, then their copies
                xn = tables.x[n].astype(float) * (tables.sign if j >= 5 else 1.0)
                w = math.exp(-((zv[t] - tables.z[n]) ** 2).sum() / (2 * tables.var_z) - (dl if j >= 5 else 0.0))
                num += w * math.exp(-0.5 * (tables.prec_x * (xv[t] - xn) ** 2).sum())
                den += w
            total += math.log(num) - math.log(den)
        assert got[g] == pytest.approx(total, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("copies_wrong", [True, False])
def test_calibration_finds_which_copies_are_needed(copies_wrong):
    tables, zv, xv = _mirror_problem(copies_wrong)
    cal = calibrate_copy_penalty(zv, xv, tables, nearest=10)
    assert set(cal["log_likelihood"]) == set(COPY_PENALTIES)
    if copies_wrong:  # rendered examples of both branches: a copy only adds a wrong vote
        assert cal["copy_penalty"] >= 8.0
    else:  # half the truth is the mirror branch, seen only through copies
        assert cal["copy_penalty"] <= 1.0


def test_no_copies_no_penalty():  # (the tables' half of this test: test_hypotheses.py)
    tables, zv, xv = _mirror_problem(True)
    kw = {k: getattr(tables, k) for k in ("z", "x", "perm", "sign", "var_z", "prec_x", "prec_d", "A", "B")}
    plain = HypothesisTables(**kw, mirror_candidates=False)
    assert calibrate_copy_penalty(zv, xv, plain) == {"copy_penalty": 0.0, "log_likelihood": {}}


def test_dynamics_residual_var_matches_loop_and_floors_pi_d():
    r = np.random.default_rng(5)
    m = 3
    A, B = 0.1 * r.standard_normal((m, m)), 0.1 * r.standard_normal((m, m))

    def f(x1, x2):
        return (2 * x1 - x2) @ (np.eye(m) + A).T + x1 @ B.T
    seqs = [r.standard_normal((T, m)) for T in (7, 2, 5)]  # the 2-frame one adds nothing
    tot, n = np.zeros(m), 0
    for s in seqs:
        for t in range(2, len(s)):
            e = s[t] - f(s[t - 1:t], s[t - 2:t - 1])[0]
            tot += e * e
            n += 1
    np.testing.assert_allclose(dynamics_residual_var(seqs, f), tot / n, rtol=1e-12)
    assert dynamics_residual_var([seqs[1]], f) is None
    # calibrate_scores: the floor only ever lowers π_d, and exactly where the training residual is larger
    N, T, d = 80, 12, 4
    xt, zt = r.standard_normal((N, m)), r.random((N, d))
    xv, zv = xt[:T] + 0.01, zt[:T] + 0.001
    plain = calibrate_scores(zv, xv, zt, xt, None, f, nearest=5)
    big = np.array([0.0, 1e6, 0.0])
    floored = calibrate_scores(zv, xv, zt, xt, None, f, nearest=5, dynamics_var=big)
    np.testing.assert_array_equal(floored["prec_d"][[0, 2]], plain["prec_d"][[0, 2]])
    assert floored["prec_d"][1] == pytest.approx(1e-6) and floored["dynamics_floored"] == 1
    assert plain["dynamics_floored"] == 0
    with pytest.raises(ValueError, match="'dynamics_var'"):
        calibrate_scores(zv, xv, zt, xt, None, f, nearest=5, dynamics_var=np.array([0.0, -1.0, 0.0]))
