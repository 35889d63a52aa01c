"""The dynamics stage and the kernel width scales, on the stage chain of the shared tiny config."""
from __future__ import annotations

import math

import pytest


def test_dynamics_and_widths(chain):
    dyn, f = chain["dynamics"], chain["features"]
    assert dyn.info["lam"] in [row["lam"] for row in dyn.info["table"]]  # λ chosen from the grid tried
    assert math.isfinite(dyn.info["spectral_radius"])
    beta_x0, beta_z0 = chain["widths"]
    assert beta_x0 > 0 and beta_z0 > 0 and math.isfinite(beta_x0) and math.isfinite(beta_z0)
    # β_x0 is the inverse mean one-step squared error: check against a loop over frames
    errs = [float((dyn.dynamics(x[t - 1: t], x[t - 2: t - 1]) - x[t: t + 1]).pow(2).sum())
            for x in f.xs_train for t in range(2, len(x))]
    assert beta_x0 == pytest.approx(1.0 / (sum(errs) / len(errs)), rel=1e-4)
