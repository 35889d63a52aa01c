"""KernelRVR: Tipping's sinc benchmark, multi-output, the scikit-learn conventions."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchsil.learning.rvr import KernelRVR, auto_nu, gaussian_kernel


def sinc_draw(seed: int, n: int = 100, noise: float = 0.1) -> tuple[torch.Tensor, torch.Tensor]:
    """Tipping (JMLR 2001): n points uniform in [-10, 10], y = sin|x| / |x| + N(0, noise^2)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, generator=g, dtype=torch.float64) * 20 - 10
    return x, torch.sinc(x / math.pi) + noise * torch.randn(n, generator=g, dtype=torch.float64)


def test_gaussian_kernel_matches_loop():
    g = torch.Generator().manual_seed(0)
    X, C = torch.randn(5, 3, generator=g, dtype=torch.float64), torch.randn(4, 3, generator=g, dtype=torch.float64)
    ref = torch.empty(5, 4, dtype=torch.float64)
    for i in range(5):
        for j in range(4):
            ref[i, j] = math.exp(-0.7 * float(((X[i] - C[j]) ** 2).sum()))
    torch.testing.assert_close(gaussian_kernel(X, C, 0.7), ref)


def test_sinc_tipping():
    """Tipping's RVM: RMS 0.0326 with 6.7 vectors (SVM 0.0378 with 45.2); ours must stay < 0.05 with < 20."""
    xt = torch.linspace(-10, 10, 1000, dtype=torch.float64)
    yt = torch.sinc(xt / math.pi)
    errs, kept = [], []
    for seed in range(5):
        x, y = sinc_draw(seed)
        rvr = KernelRVR(gamma=0.1).fit(x, y)
        errs.append(float(((rvr.predict(xt) - yt) ** 2).mean().sqrt()))
        kept.append(rvr.relevance_.numel())
        assert rvr.converged_
    assert sum(errs) / len(errs) < 0.05
    assert sum(kept) / len(kept) < 20
    assert max(kept) < 20


def test_smoke(device, dtype):
    x, y = sinc_draw(0)
    rvr = KernelRVR(gamma=0.1, device=device).fit(x.to(dtype), y.to(dtype))
    pred = rvr.predict(x.to(device, dtype))
    assert pred.shape == (100,) and pred.dtype == dtype and pred.device.type == device.type
    assert rvr.relevance_vectors_.shape == (rvr.relevance_.numel(), 1)
    assert rvr.coef_.shape == (rvr.relevance_.numel(),) and rvr.n_iter_ >= 1


def test_multi_output_shares_relevance_set():
    x, y = sinc_draw(1)
    Y = torch.stack([y, -2 * y + 1], 1)
    rvr = KernelRVR(gamma=0.1).fit(x[:, None], Y)
    assert rvr.coef_.shape == (rvr.relevance_.numel(), 2) and rvr.intercept_.shape == (2,)
    pred = rvr.predict(x[:, None])
    assert pred.shape == (100, 2)
    # the second output is an affine image of the first: predictions follow it
    torch.testing.assert_close(pred[:, 1], -2 * pred[:, 0] + 1, atol=0.05, rtol=0)


def test_numpy_in_numpy_out_and_predict_matches_kernel_sum():
    x, y = sinc_draw(2)
    rvr = KernelRVR(gamma=0.1, nu=0.01).fit(x.numpy(), y.numpy())
    assert rvr.nu_ == 0.01
    xq = np.linspace(-5, 5, 7)
    pred = rvr.predict(xq)
    assert isinstance(pred, np.ndarray) and pred.shape == (7,)
    ref = [float(rvr.intercept_) + sum(float(c) * math.exp(-0.1 * (q - float(v)) ** 2)
                                       for c, v in zip(rvr.coef_, rvr.relevance_vectors_[:, 0])) for q in xq]
    np.testing.assert_allclose(pred, ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(rvr.relevance_vectors_[:, 0], torch.as_tensor(x.numpy())[rvr.relevance_])


def test_constructor_only_stores_and_fit_validates():
    rvr = KernelRVR(gamma=-1.0, nu="bogus", max_iter=0.5)  # no error yet (scikit-learn convention)
    assert rvr.get_params()["gamma"] == -1.0
    x, y = sinc_draw(0)
    with pytest.raises((ValueError, TypeError), match="'nu'"):
        rvr.fit(x, y)
    with pytest.raises(ValueError, match="'gamma'"):
        KernelRVR(gamma=-1.0).fit(x, y)
    with pytest.raises(TypeError, match="'max_iter'"):
        KernelRVR(max_iter=0.5).fit(x, y)
    with pytest.raises(ValueError, match="'Y'"):
        KernelRVR().fit(x, y[:-1])
    with pytest.raises(RuntimeError, match="not fitted"):
        KernelRVR().predict(x)


def test_auto_nu_tracks_the_noise():
    """nu="auto" = sigma2 (1 + ln M) M / 2 (M / 2 for one output) with sigma2 re-estimated from the sparse fits:
    close to the true 0.1^2, and falling from the first (largest) estimate."""
    fits = [KernelRVR(gamma=0.1).fit(*sinc_draw(s)) for s in range(4)]
    est = [f.sigma2_ for f in fits]
    assert 0.006 < sum(est) / len(est) < 0.014
    assert all(f.nu_ == pytest.approx(0.5 * f.sigma2_) for f in fits)
    for f in fits:
        s2 = [p[0] for p in f.noise_path_]
        assert s2 == sorted(s2, reverse=True) and s2[-1] == f.sigma2_ and len(s2) >= 2
    assert auto_nu(0.02, 10) == pytest.approx(0.5 * 0.02 * 10 * (1 + math.log(10)))
    with pytest.raises(ValueError, match="'n_outputs'"):
        auto_nu(0.02, 0)


def _sparse_problem(n, d, m, centres, noise, seed):
    """Y = K(Z, C) W + noise: soft-histogram inputs, C drawn from them, median kernel value 1/20."""
    g = torch.Generator().manual_seed(seed)
    def draw(k):
        return torch.softmax(torch.randn(k, d, generator=g, dtype=torch.float64), 1)
    Z, Zt = draw(n), draw(n)
    C = Z[torch.randperm(n, generator=g)[:centres]]
    sq = torch.cdist(Z, Z).square()
    gamma = math.log(20.0) / float(sq[torch.triu_indices(n, n, 1).unbind()].median())
    W = torch.randn(centres, m, generator=g, dtype=torch.float64)
    F, Ft = gaussian_kernel(Z, C, gamma) @ W, gaussian_kernel(Zt, C, gamma) @ W
    sd = float(F.std())
    return Z, F + noise * sd * torch.randn(F.shape, generator=g, dtype=torch.float64), Zt, Ft, gamma, sd


@pytest.mark.parametrize("m,noise,seed,most", [(30, 0.05, 0, 25), (4, 0.1, 1, 40)])
def test_defaults_prune_a_multi_output_sparse_problem(m, noise, seed, most):
    # the tracker-shaped failure of nu = M sigma2 / 2 with the ridge noise estimate (it kept every column)
    Z, Y, Zt, Ft, gamma, sd = _sparse_problem(500, 60, m, 20, noise, seed)
    rvr = KernelRVR(gamma=gamma).fit(Z, Y)
    assert 20 <= rvr.relevance_.numel() <= most  # 20 true centres (few outputs: a looser pruning, measured 35)
    assert float((rvr.predict(Zt) - Ft).square().mean().sqrt()) < 0.1 * sd


def test_defaults_do_not_collapse_a_dense_problem():
    # a wiggly 1-D curve that needs many narrow kernels: the defaults must keep them and fit as well as the ridge
    g = torch.Generator().manual_seed(3)
    x = torch.rand(300, generator=g, dtype=torch.float64) * 10
    f = lambda t: torch.sin(2.1 * t) + 0.7 * torch.sin(5.3 * t + 1.0) + 0.4 * torch.cos(8.9 * t)  # noqa: E731
    y = f(x) + 0.05 * torch.randn(300, generator=g, dtype=torch.float64)
    xt = torch.linspace(0.2, 9.8, 500, dtype=torch.float64)
    rvr = KernelRVR(gamma=20.0).fit(x, y)
    ridge = KernelRVR(gamma=20.0, nu=0.0).fit(x, y)
    err = float((rvr.predict(xt) - f(xt)).square().mean().sqrt())
    err_ridge = float((ridge.predict(xt) - f(xt)).square().mean().sqrt())
    assert rvr.relevance_.numel() >= 40
    assert err < 1.5 * err_ridge and err < 0.1
