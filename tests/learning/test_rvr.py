"""KernelRVR: Tipping's sinc benchmark, multi-output, the scikit-learn conventions."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchsil.learning.rvr import KernelRVR, gaussian_kernel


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
    """nu="auto" = M * sigma2 / 2 with sigma2 estimated from the ridge fit: close to the true 0.1^2."""
    fits = [KernelRVR(gamma=0.1).fit(*sinc_draw(s)) for s in range(4)]
    est = [f.sigma2_ for f in fits]
    assert 0.006 < sum(est) / len(est) < 0.014
    assert all(f.nu_ == pytest.approx(0.5 * f.sigma2_) for f in fits)
