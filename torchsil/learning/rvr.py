"""``KernelRVR``: a general-purpose Gaussian-kernel relevance vector regressor built on :func:`fit_bridge`.

One Gaussian kernel sits on every training point; the bridge algorithm (paper fig. 4) keeps a sparse set of
them, shared by all outputs. Small and scikit-learn shaped, for use outside the tracker and for comparing the
bridge trainer with other RVM implementations (``benchmarks/bench_rvm.py``).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape
from torchsil.learning.bridge import fit_bridge
from torchsil.learning.kernels import squared_distances

__all__ = ["KernelRVR", "gaussian_kernel", "auto_nu"]


def gaussian_kernel(X: Tensor, C: Tensor, gamma: float) -> Tensor:
    """``K[i, j] = exp(-gamma ||X_i - C_j||^2)``.

    Args:
        X: points; C: centres (same feature count); gamma: inverse squared width, > 0.

    Returns:
        the kernel matrix, in the dtype and on the device of ``X``.

    Shape:
        X: [N, d], C: [P, d] -> [N, P].
    """
    dims = check_shape(X, "X", ["N", "d"])
    check_shape(C, "C", ["P", dims["d"]])
    check_param("gamma", gamma, kind=(int, float), low=0.0, low_open=True)
    d2 = squared_distances(X, C)  # [N, P]
    return torch.exp(-gamma * d2.clamp_min(0.0))


class KernelRVR:
    """Gaussian-kernel relevance vector regression, trained with the bridge algorithm (paper fig. 4).

    The constructor only stores its arguments; they are checked by :meth:`fit`.

    Args:
        gamma: kernel ``exp(-gamma ||x - x'||^2)``; "scale" uses ``1 / (d * X.var())`` (scikit-learn's SVR rule).
        nu: the ``nu log ||w_j||`` prior strength in squared output units. "auto" estimates it from the data:
            ``nu = sigma2 * M * (1 + ln M) / 2`` (:func:`auto_nu`) with the noise variance sigma2 re-estimated
            from the sparse fits, RVM fashion: start from the per-output variance of Y (all of it taken for
            noise: a large nu, few columns), then ``sigma2 = RSS / (N - k)`` of the fit with k kept columns
            (Tipping's re-estimate with every kept column a well-determined parameter), never below the ridge
            estimate ``RSS / (N - tr H)`` of step 0, until it falls by less than 10 % (usually 2-4 bridge fits;
            ``noise_path_`` lists them). Why: in the bridge objective a column stays when it lowers the RSS
            by more than about 2 nu, and with the Bayesian reading of :func:`fit_bridge` (Notes) a pure-noise
            column lowers it by sigma2 times a chi-square with M degrees of freedom. ``M sigma2 / 2`` (the
            previous default, the RVM's ``q^2 > s`` test summed over the outputs) sits at that chi-square's
            mean: with one output it is the measured best on Tipping's sinc (30 draws: 0.0339 RMS, 5.9
            vectors; 1.0: 0.0350, 5.5), but with M = 55 half of the noise columns pass it, and where the ridge
            interpolates (N close to the number of columns, a kernel matrix near the identity) its noise
            estimate is low too: the tracker-shaped problem of ``benchmarks/bench_rvm.py`` kept 1,000 of
            1,000 columns. The ``(1 + ln M)`` factor keeps the sinc value at M = 1 and grows with M; with the
            re-estimated sigma2 that problem keeps its 40 true centres (docs/studies/rvm_benchmark.md has it and the
            variations it was not tuned on).
        bias: add a constant column that is always kept (the intercept).
        ridge, max_iter, tol, prune_tol: passed to :func:`fit_bridge`.
        device: where to fit; None: the device of ``X`` (CPU for NumPy input).
        progress: tqdm bar over the bridge iterations.

    Fitted attributes:
        relevance_ (Tensor[k] long, indices into the training X), relevance_vectors_ ([k, d]), coef_ ([k, M],
        or [k] for 1-D targets), intercept_ ([M] or scalar tensor), gamma_, nu_, sigma2_ (the noise estimate,
        when nu="auto"), noise_path_ (nu="auto": ``(sigma2, kept columns)`` per bridge fit), n_iter_,
        converged_, history_ (of the last bridge fit).

    Notes:
        paper symbols: coef_ is the transpose of the weight matrix A of fig. 4 restricted to the kept
        columns; nu is the paper's nu.

    Example:
        >>> x = torch.linspace(-10, 10, 100, dtype=torch.float64)[:, None]
        >>> y = torch.sinc(x[:, 0] / torch.pi)
        >>> rvr = KernelRVR(gamma=0.1, nu=1e-4).fit(x, y)  # noise-free: a small nu
        >>> bool((rvr.predict(x) - y).abs().max() < 0.05), rvr.relevance_.numel() < 20
        (True, True)
    """

    _params = {  # declarative validation table, checked at fit
        "nu": dict(kind=(int, float), low=0.0),
        "ridge": dict(kind=(int, float), low=0.0, low_open=True),
        "max_iter": dict(kind=int, low=0),
        "tol": dict(kind=(int, float), low=0.0),
        "prune_tol": dict(kind=(int, float), low=0.0, high=1.0, high_open=True),
    }

    def __init__(self, gamma: float | str = "scale", nu: float | str = "auto", bias: bool = True,
                 ridge: float = 1e-3, max_iter: int = 100, tol: float = 1e-4, prune_tol: float = 1e-4,
                 device: str | torch.device | None = None, progress: bool = False):
        self.gamma = gamma
        self.nu = nu
        self.bias = bias
        self.ridge = ridge
        self.max_iter = max_iter
        self.tol = tol
        self.prune_tol = prune_tol
        self.device = device
        self.progress = progress

    def get_params(self) -> dict[str, Any]:
        """The constructor arguments."""
        return {k: getattr(self, k) for k in ("gamma", "nu", "bias", "ridge", "max_iter", "tol", "prune_tol",
                                               "device", "progress")}

    def __repr__(self) -> str:
        return "KernelRVR(" + ", ".join(f"{k}={v!r}" for k, v in self.get_params().items()) + ")"

    def _validate(self) -> None:
        for name, spec in self._params.items():
            value = getattr(self, name)
            if name == "nu" and value == "auto":
                continue
            check_param(name, value, **spec)
        if self.gamma != "scale":
            check_param("gamma", self.gamma, kind=(int, float), low=0.0, low_open=True)
        check_param("bias", self.bias, kind=bool)

    def _as_tensor(self, X: Any, name: str, device: torch.device | None) -> Tensor:
        t = torch.as_tensor(X)
        if not t.is_floating_point():
            t = t.to(torch.float64)
        if t.ndim == 1:
            t = t[:, None]
        check_shape(t, name, ["N", "d"])
        return t if device is None else t.to(device)

    def fit(self, X: Any, Y: Any) -> "KernelRVR":
        """Fit on X [N, d] (or [N]) and Y [N, M] (or [N]); tensors or arrays. Returns self."""
        self._validate()
        X_t = self._as_tensor(X, "X", None if self.device is None else torch.device(self.device))
        Y_t = torch.as_tensor(Y, device=X_t.device)
        self._y_1d = Y_t.ndim == 1
        Y_t = (Y_t[:, None] if self._y_1d else Y_t).to(X_t.dtype)
        N, d = X_t.shape
        check_shape(Y_t, "Y", [N, "M"])
        if N < 1:
            raise ValueError(f"'X' must hold at least one sample, got shape {list(X_t.shape)} instead")
        M = Y_t.shape[1]
        if self.gamma == "scale":
            var = float(X_t.to(torch.float64).var(unbiased=False)) if N > 1 else 0.0
            self.gamma_ = 1.0 / (d * var) if var > 0 else 1.0
        else:
            self.gamma_ = float(self.gamma)
        Phi = gaussian_kernel(X_t, X_t, self.gamma_)  # [N, N]
        always_keep = torch.zeros(N + int(self.bias), dtype=torch.bool, device=X_t.device)
        if self.bias:
            Phi = torch.cat([Phi, torch.ones(N, 1, dtype=Phi.dtype, device=Phi.device)], 1)
            always_keep[-1] = True
        fit = dict(ridge=self.ridge, max_iter=self.max_iter, tol=self.tol, prune_tol=self.prune_tol,
                   always_keep=always_keep, progress=self.progress)
        if self.nu == "auto":
            res, self.nu_, self.sigma2_, self.noise_path_ = _fit_auto_nu(Phi, Y_t, fit)
        else:
            self.nu_ = float(self.nu)
            res = fit_bridge(Phi, Y_t, self.nu_, **fit)
        is_kernel = res.keep < N
        self.relevance_ = res.keep[is_kernel]
        self.relevance_vectors_ = X_t[self.relevance_]
        coef = res.weights[is_kernel]  # [k, M]
        intercept = res.weights[~is_kernel][0] if self.bias else torch.zeros(M, dtype=coef.dtype, device=coef.device)
        self.coef_ = coef[:, 0] if self._y_1d else coef
        self.intercept_ = intercept[0] if self._y_1d else intercept
        self.n_iter_ = res.n_iter
        self.converged_ = res.converged
        self.history_ = res.history
        return self

    def predict(self, X: Any) -> Any:
        """Predictions for X [N, d] (or [N]): [N, M], or [N] after 1-D targets; NumPy in, NumPy out."""
        if not hasattr(self, "coef_"):
            raise RuntimeError("this KernelRVR is not fitted yet: call fit(X, Y) first")
        X_t = self._as_tensor(X, "X", self.relevance_vectors_.device).to(self.relevance_vectors_.dtype)
        check_shape(X_t, "X", ["N", self.relevance_vectors_.shape[1]])
        K = gaussian_kernel(X_t, self.relevance_vectors_, self.gamma_)  # [N, k]
        coef = self.coef_[:, None] if self._y_1d else self.coef_
        out = K @ coef + (self.intercept_ if not self._y_1d else self.intercept_[None])
        out = out[:, 0] if self._y_1d else out
        return out.cpu().numpy() if isinstance(X, np.ndarray) else out


def auto_nu(sigma2: float, n_outputs: int) -> float:
    """The default prior strength ``nu = sigma2 * M * (1 + ln M) / 2`` for noise variance sigma2 and M outputs
    (the reasoning: :class:`KernelRVR`, argument ``nu``).

    Example:
        >>> auto_nu(0.01, 1), round(auto_nu(0.01, 55), 4)
        (0.005, 1.377)
    """
    check_param("sigma2", sigma2, kind=(int, float), low=0.0)
    check_param("n_outputs", n_outputs, kind=int, low=1)
    return 0.5 * sigma2 * n_outputs * (1.0 + math.log(n_outputs))


def _fit_auto_nu(Phi: Tensor, Y: Tensor, fit: dict, max_rounds: int = 8):
    """Bridge fits with ``nu = auto_nu(sigma2, M)`` and the noise variance re-estimated from the sparse fit.

    Starts from the per-output variance of Y (all of it noise: a large nu, a very sparse fit) and sets
    ``sigma2 = RSS / (N - k)`` of the fit with k kept columns (Tipping's re-estimate with every kept column a
    well-determined parameter), never below the ridge estimate of :func:`_noise_variance`; stops when sigma2
    falls by less than 10 %. Returns (the last fit, nu, sigma2, [(sigma2, kept columns) per round]).
    """
    N, M = Y.shape
    floor = _noise_variance(Phi, Y, fit["ridge"])
    sigma2 = max(float(Y.to(torch.float64).var(dim=0, unbiased=False).mean()), floor)
    path = []
    for _ in range(max_rounds):
        nu = auto_nu(sigma2, M)
        res = fit_bridge(Phi, Y, nu, **fit)
        k = res.keep.numel()
        R = (Y - Phi[:, res.keep] @ res.weights).to(torch.float64)
        new = max(float((R * R).sum()) / M / max(N - k, 1), floor)
        path.append((sigma2, k))
        if new >= 0.9 * sigma2:
            break
        sigma2 = new
    return res, nu, sigma2, path


def _noise_variance(Phi: Tensor, Y: Tensor, ridge: float) -> float:
    """sigma^2 = RSS / (N - tr H) (per output, averaged) of the ridge fit of step 0 of :func:`fit_bridge`
    (per-column ridge ``lam_j = ridge * ||Phi_j||^2``), with ``tr H = tr((G + Lam)^-1 G)
    = P - sum_j lam_j [(G + Lam)^-1]_jj`` and the inverse's diagonal from the Cholesky factor."""
    F = Phi.to(torch.float64)
    T = Y.to(torch.float64)
    N, P = F.shape
    G = F.T @ F  # [P, P]
    col_sq = G.diagonal()
    lam = ridge * torch.where(col_sq > 0, col_sq, col_sq.mean().clamp_min(1.0))
    A = G + torch.diag(lam)
    L, info = torch.linalg.cholesky_ex(A)
    if int(info) == 0:
        W = torch.cholesky_solve(F.T @ T, L)
        L_inv = torch.linalg.solve_triangular(L, torch.eye(P, dtype=F.dtype, device=F.device), upper=False)
        df = P - float((lam * (L_inv * L_inv).sum(0)).sum())
    else:  # numerically singular even with the ridge: least squares, every column a degree of freedom
        W = torch.linalg.lstsq(A, F.T @ T, driver="gelsd" if A.device.type == "cpu" else "gels").solution
        df = float(min(N, P))
    R = T - F @ W
    rss = float((R * R).sum()) / T.shape[1]
    return rss / max(N - df, 1.0)
