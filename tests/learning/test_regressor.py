"""SparseKernelRegressor (paper eqs. 3-4) against a per-basis loop; observation-only variant; state round trip."""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.learning.regressor import SparseKernelRegressor, kernel_activity


def _module(p=6, m=4, d=5, per_dim=False, observation_only=False, seed=0, dtype=torch.float64, device="cpu",
            linear_z=False):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    beta_x = (0.05 + torch.rand(m, generator=g, dtype=torch.float64)) if per_dim else torch.tensor(0.3)
    mod = SparseKernelRegressor(r(p, m), torch.rand(p, d, generator=g, dtype=torch.float64), r(m, p),
                                torch.eye(m, dtype=torch.float64) * 0.9 + 0.05 * r(m, m), r(m), beta_x,
                                torch.tensor(2.0), observation_only=observation_only,
                                L=r(m, d) if linear_z else None)
    return mod.to(device=device, dtype=dtype)


def _reference(mod: SparseKernelRegressor, x_hat: torch.Tensor, z: torch.Tensor):
    """Slow eqs. 3-4: one basis function and one output at a time."""
    B, m = x_hat.shape
    p = mod.num_relevance
    bx = mod.beta_x.expand(m) if mod.beta_x.ndim == 0 else mod.beta_x
    act = torch.zeros(B, p, dtype=torch.float64)
    out = torch.zeros(B, m, dtype=torch.float64)
    for b in range(B):
        for k in range(p):
            kx = 1.0 if mod.observation_only else math.exp(
                -sum(float(bx[i]) * float(x_hat[b, i] - mod.x_k[k, i]) ** 2 for i in range(m)))
            kz = math.exp(-float(mod.beta_z) * float(((z[b] - mod.z_k[k]) ** 2).sum()))
            act[b, k] = kx * kz
        for i in range(m):
            c = 0.0 if mod.observation_only else sum(float(mod.C[i, j]) * float(x_hat[b, j]) for j in range(m))
            lz = sum(float(mod.L[i, j]) * float(z[b, j]) for j in range(z.shape[1]))
            out[b, i] = c + sum(float(mod.D[i, k]) * float(act[b, k]) for k in range(p)) + lz + float(mod.bias[i])
    return out, act


@pytest.mark.parametrize("linear_z", [False, True])
@pytest.mark.parametrize("per_dim", [False, True])
@pytest.mark.parametrize("observation_only", [False, True])
def test_matches_per_basis_loop(per_dim, observation_only, linear_z):
    mod = _module(per_dim=per_dim, observation_only=observation_only, linear_z=linear_z)
    assert mod.uses_linear_z == linear_z
    g = torch.Generator().manual_seed(1)
    x_hat = mod.x_k[[0, 3, 5]] + 0.5 * torch.randn(3, 4, generator=g, dtype=torch.float64)
    z = mod.z_k[[0, 3, 5]] + 0.1 * torch.randn(3, 5, generator=g, dtype=torch.float64)
    x, act = mod(x_hat, z)
    ref_x, ref_act = _reference(mod, x_hat, z)
    torch.testing.assert_close(act, ref_act)
    torch.testing.assert_close(x, ref_x)
    assert act.max() > 0.05  # the comparison is not between vanishing numbers


def test_smoke(device, dtype):
    mod = _module(dtype=dtype, device=device)
    x, act = mod(torch.randn(7, 4, device=device, dtype=dtype), torch.rand(7, 5, device=device, dtype=dtype))
    assert x.shape == (7, 4) and act.shape == (7, 6) and x.dtype == dtype and act.device.type == device.type
    assert mod.num_relevance == 6
    assert set(dict(mod.named_buffers())) == {"x_k", "z_k", "D", "C", "bias", "beta_x", "beta_z", "L"}


def test_observation_only_ignores_x_hat():
    mod = _module(observation_only=True)
    assert bool((mod.C == 0).all())
    z = torch.rand(3, 5, dtype=torch.float64)
    a, act_a = mod(torch.zeros(3, 4, dtype=torch.float64), z)
    b, act_b = mod(100 * torch.randn(3, 4, dtype=torch.float64), z)
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(act_a, act_b)


def test_no_relevance_vectors():
    m, d = 3, 5
    mod = SparseKernelRegressor(torch.zeros(0, m), torch.zeros(0, d), torch.zeros(m, 0), torch.eye(m) * 0.5,
                                torch.ones(m), 1.0, 1.0)
    x_hat = torch.randn(2, m)
    x, act = mod(x_hat, torch.rand(2, d))
    assert act.shape == (2, 0) and mod.num_relevance == 0
    torch.testing.assert_close(x, 0.5 * x_hat + 1)


@pytest.mark.parametrize("linear_z", [False, True])
def test_state_dict_round_trip(linear_z):
    mod = _module(per_dim=True, observation_only=True, linear_z=linear_z)
    state = mod.state_dict()
    assert state["_extra_state"] == {"observation_only": True, "normalise": False}
    back = SparseKernelRegressor.from_state_dict(state)
    assert back.observation_only and back.num_relevance == mod.num_relevance and back.uses_linear_z == linear_z
    x_hat, z = torch.randn(4, 4, dtype=torch.float64), torch.rand(4, 5, dtype=torch.float64)
    torch.testing.assert_close(back(x_hat, z)[0], mod(x_hat, z)[0])


def test_state_saved_before_the_linear_term_reads_as_zeros():
    """A state_dict written before the module had ``L`` (older model.pt files) loads, with L = 0."""
    mod = _module()
    state = {k: v for k, v in mod.state_dict().items() if k != "L"}
    back = SparseKernelRegressor.from_state_dict(state)
    assert not back.uses_linear_z and bool((back.L == 0).all()) and back.L.shape == (4, 5)
    x_hat, z = torch.randn(4, 4, dtype=torch.float64), torch.rand(4, 5, dtype=torch.float64)
    torch.testing.assert_close(back(x_hat, z)[0], mod(x_hat, z)[0])


def test_exception():
    with pytest.raises(ValueError, match="'D'"):
        SparseKernelRegressor(torch.zeros(2, 3), torch.zeros(2, 4), torch.zeros(3, 5), torch.eye(3), torch.zeros(3),
                              1.0, 1.0)
    with pytest.raises(ValueError, match="'beta_x'"):
        SparseKernelRegressor(torch.zeros(2, 3), torch.zeros(2, 4), torch.zeros(3, 2), torch.eye(3), torch.zeros(3),
                              torch.ones(2), 1.0)
    with pytest.raises(ValueError, match="'L'"):
        SparseKernelRegressor(torch.zeros(2, 3), torch.zeros(2, 4), torch.zeros(3, 2), torch.eye(3), torch.zeros(3),
                              1.0, 1.0, L=torch.zeros(4, 3))
    mod = _module()
    with pytest.raises(ValueError, match="'z'"):
        mod(torch.zeros(2, 4, dtype=torch.float64), torch.zeros(3, 5, dtype=torch.float64))
    with pytest.raises(ValueError, match="'x_hat'"):
        mod(torch.zeros(2, 3, dtype=torch.float64), torch.zeros(2, 5, dtype=torch.float64))
    with pytest.raises(ValueError, match="'z_k'"):
        kernel_activity(torch.zeros(1, 4), torch.zeros(1, 5), torch.zeros(2, 4), torch.zeros(2, 6),
                        torch.tensor(1.0), torch.tensor(1.0))


def test_dtype_mismatch_names_the_argument():
    mod = _module()  # float64
    with pytest.raises(TypeError, match="'x_hat'"):
        mod(torch.zeros(2, 4), torch.zeros(2, 5, dtype=torch.float64))


def test_normalised_basis_matches_loop_reference():
    """normalise=True regresses on phi / sum phi: checked against a per-basis loop."""
    g = torch.Generator().manual_seed(5)
    p, m, d = 7, 3, 4
    x_k, z_k = torch.randn(p, m, generator=g, dtype=torch.float64), torch.rand(p, d, generator=g, dtype=torch.float64)
    D, C = torch.randn(m, p, generator=g, dtype=torch.float64), 0.5 * torch.eye(m, dtype=torch.float64)
    bias = torch.randn(m, generator=g, dtype=torch.float64)
    mod = SparseKernelRegressor(x_k, z_k, D, C, bias, 0.3, 2.0, normalise=True)
    x_hat, z = 4 * torch.randn(5, m, generator=g, dtype=torch.float64), torch.rand(5, d, generator=g, dtype=torch.float64)
    x, act = mod(x_hat, z)
    for b in range(5):
        phi = [math.exp(-0.3 * float(((x_hat[b] - x_k[k]) ** 2).sum()) - 2.0 * float(((z[b] - z_k[k]) ** 2).sum()))
               for k in range(p)]
        total = sum(phi)
        ref = 0.5 * x_hat[b] + bias + sum(D[:, k] * (phi[k] / total) for k in range(p))
        torch.testing.assert_close(x[b], ref)
        torch.testing.assert_close(act[b], torch.tensor(phi, dtype=torch.float64))
    # far from every centre the unnormalised basis falls silent, the normalised one still answers
    far = mod(x_hat + 1e3, z)[0]
    assert torch.isfinite(far).all()
    back = SparseKernelRegressor.from_state_dict(mod.state_dict())
    assert back.normalise
    torch.testing.assert_close(back(x_hat, z)[0], x)
