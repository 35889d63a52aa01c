"""Dynamics (paper eq. 2): forward vs a loop, recovery of a known model, sequence boundaries, stability."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.learning.dynamics import Dynamics, fit_dynamics


def _known_model(m: int, seed: int = 0, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """A stable damped model: small random A, B with companion spectral radius < 1."""
    g = torch.Generator().manual_seed(seed)
    A = -0.15 * torch.eye(m, dtype=dtype) + 0.03 * torch.randn(m, m, generator=g, dtype=dtype)
    B = -0.05 * torch.eye(m, dtype=dtype) + 0.03 * torch.randn(m, m, generator=g, dtype=dtype)
    assert Dynamics(A, B).companion_spectral_radius() < 1.0
    return A, B


def _simulate(A, B, T: int, seed: int, noise: float, offset: float = 0.0) -> torch.Tensor:
    """x_t = (I+A)(2x_{t-1} - x_{t-2}) + B x_{t-1} + noise, written out per component (slow reference)."""
    m = A.shape[0]
    g = torch.Generator().manual_seed(seed)
    x = torch.zeros(T, m, dtype=A.dtype)
    x[0] = offset + 3.0 * torch.randn(m, generator=g, dtype=A.dtype)
    x[1] = x[0] + torch.randn(m, generator=g, dtype=A.dtype)
    for t in range(2, T):
        for i in range(m):
            acc = 0.0
            for j in range(m):
                u = 2.0 * x[t - 1, j] - x[t - 2, j]
                acc += ((1.0 if i == j else 0.0) + A[i, j]) * u + B[i, j] * x[t - 1, j]
            x[t, i] = acc
        x[t] += noise * torch.randn(m, generator=g, dtype=A.dtype)
    return x


def test_smoke(device, dtype):
    A, B = _known_model(4)
    dyn = Dynamics(A.to(device, dtype), B.to(device, dtype))
    out = dyn(torch.randn(7, 4, device=device, dtype=dtype), torch.randn(7, 4, device=device, dtype=dtype))
    assert out.shape == (7, 4) and out.dtype == dtype and out.device.type == device.type
    assert "A" in dict(dyn.named_buffers()) and "B" in dict(dyn.named_buffers())


def test_forward_matches_loop():
    A, B = _known_model(5, seed=1)
    dyn = Dynamics(A, B)
    g = torch.Generator().manual_seed(2)
    x1, x2 = torch.randn(3, 5, generator=g, dtype=torch.float64), torch.randn(3, 5, generator=g, dtype=torch.float64)
    ref = torch.zeros(3, 5, dtype=torch.float64)
    for b in range(3):
        for i in range(5):
            for j in range(5):
                ref[b, i] += ((1.0 if i == j else 0.0) + A[i, j]) * (2 * x1[b, j] - x2[b, j]) + B[i, j] * x1[b, j]
    torch.testing.assert_close(dyn(x1, x2), ref)


def test_rollout_matches_repeated_forward():
    A, B = _known_model(3)
    dyn = Dynamics(A, B)
    x0, x1 = torch.randn(2, 3, dtype=torch.float64), torch.randn(2, 3, dtype=torch.float64)
    roll = dyn.rollout(x0, x1, 6)
    assert roll.shape == (2, 6, 3)
    a, b = x0, x1
    for k in range(6):
        a, b = b, dyn(b, a)
        torch.testing.assert_close(roll[:, k], b)
    assert dyn.rollout(x0[0], x1[0], 4).shape == (4, 3)
    assert dyn.rollout(x0, x1, 0).shape == (2, 0, 3)


def test_exception():
    A, B = _known_model(3)
    with pytest.raises(ValueError, match="'B'"):
        Dynamics(A, B[:2])
    dyn = Dynamics(A, B)
    with pytest.raises(ValueError, match="'x_prev'"):
        dyn(torch.zeros(2, 4, dtype=torch.float64), torch.zeros(2, 3, dtype=torch.float64))
    with pytest.raises(TypeError, match="'sequences'"):
        fit_dynamics(torch.zeros(10, 3))
    with pytest.raises(ValueError, match="'lam'"):
        fit_dynamics([torch.zeros(10, 3)], lam=-1.0)
    with pytest.raises(ValueError, match="'validation'"):
        fit_dynamics([torch.randn(10, 3)], lam=[1e-3, 1e-2])
    with pytest.raises(TypeError, match="'x_prev'"):
        dyn(torch.zeros(2, 3), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="3 or more"):
        fit_dynamics([torch.zeros(2, 3)], lam=1e-3)


def test_recovers_known_model():
    A, B = _known_model(4, seed=3)
    seqs = [_simulate(A, B, 400, seed=s, noise=0.5) for s in range(4)]
    dyn, info = fit_dynamics(seqs, lam=1e-8)
    assert info["n_triples"] == 4 * 398
    assert (dyn.A - A).abs().max() < 0.05 and (dyn.B - B).abs().max() < 0.05
    # noise-free data: exact recovery
    clean = [_simulate(A, B, 40, seed=s, noise=0.0) for s in range(6)]
    dyn, _ = fit_dynamics(clean, lam=0.0)
    torch.testing.assert_close(dyn.A, A, atol=1e-6, rtol=0)
    torch.testing.assert_close(dyn.B, B, atol=1e-6, rtol=0)


@pytest.mark.parametrize("standardize", [True, False])
def test_never_crosses_sequence_boundaries(standardize):
    """Regression guard: a triple spanning two sequences (here 100 units apart) would bias A and B."""
    A, B = _known_model(3, seed=4)
    seqs = [_simulate(A, B, 30, seed=s, noise=0.0, offset=100.0 * s) for s in range(4)]
    dyn, _ = fit_dynamics(seqs, lam=0.0, standardize=standardize)
    torch.testing.assert_close(dyn.A, A, atol=1e-6, rtol=0)
    torch.testing.assert_close(dyn.B, B, atol=1e-6, rtol=0)
    # the same data glued into one sequence is NOT fitted exactly: the test above can fail
    glued, _ = fit_dynamics([torch.cat(seqs, 0)], lam=0.0, standardize=standardize)
    assert (glued.A - A).abs().max() > 1e-3


def test_spectral_radius():
    m = 3
    zero = Dynamics(torch.zeros(m, m, dtype=torch.float64), torch.zeros(m, m, dtype=torch.float64))
    assert math.isclose(zero.companion_spectral_radius(), 1.0, rel_tol=1e-6)  # constant velocity: marginal
    A, B = _known_model(m, seed=5)
    dyn = Dynamics(A, B)
    # slow reference: the radius is the decay rate of a long rollout's norm
    x = dyn.rollout(torch.ones(m, dtype=torch.float64), 2 * torch.ones(m, dtype=torch.float64), 400)
    rate = (x[-1].norm() / x[-101].norm()) ** (1 / 100)
    assert abs(float(rate) - dyn.companion_spectral_radius()) < 0.02


def test_lambda_selection_and_table(device):
    A, B = _known_model(4, seed=6)
    train = [_simulate(A, B, 120, seed=s, noise=0.3).to(device) for s in range(3)]
    val = [_simulate(A, B, 120, seed=10, noise=0.3).to(device)]
    lams = [1e-6, 1e-3, 1e-1, 10.0]
    dyn, info = fit_dynamics(train, lam=lams, validation=val)
    assert info["selection"] == "validation"
    assert [r["lam"] for r in info["table"]] == lams
    stable = [r for r in info["table"] if r["spectral_radius"] < 1]
    assert info["lam"] == min(stable, key=lambda r: r["val_rms"])["lam"]
    assert info["spectral_radius"] < 1.0
    assert all(r["val_rms_10"] >= r["val_rms"] * 0.5 for r in info["table"])
    assert dyn.A.device.type == device.type
    # without validation: leave one sequence out
    _, info2 = fit_dynamics(train, lam=lams)
    assert info2["selection"] == "leave-one-sequence-out" and len(info2["table"]) == len(lams)


def test_stronger_ridge_damps():
    """Large lam shrinks A, B to 0, i.e. towards constant velocity (radius -> 1); the fit stays finite."""
    A, B = _known_model(3, seed=7)
    seqs = [_simulate(A, B, 200, seed=s, noise=0.3) for s in range(2)]
    small, _ = fit_dynamics(seqs, lam=1e-6)
    big, _ = fit_dynamics(seqs, lam=1e6)
    assert big.A.abs().max() < 1e-3 and big.B.abs().max() < 1e-3
    assert small.A.abs().max() > big.A.abs().max()
