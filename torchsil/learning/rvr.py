"""``KernelRVR``: a general-purpose Gaussian-kernel relevance vector regressor built on :func:`fit_bridge`.

One Gaussian kernel sits on every training point; the bridge algorithm (paper fig. 4) keeps a sparse set of
them, shared by all outputs. Small and scikit-learn shaped, for use outside the tracker and for comparing the
bridge trainer with other RVM implementations (``benchmarks/bench_rvm.py``).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape
from torchsil.learning.bridge import fit_bridge
from torchsil.learning.kernels import squared_distances

__all__ = ["KernelRVR", "gaussian_kernel"]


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
        nu: the ``nu log ||w_j||`` prior strength in squared output units; "auto" uses ``nu = M * sigma2 / 2``
            with ``sigma2 = RSS / (N - tr H)``, the noise variance estimated from the ridge fit of step 0 (H its
            hat matrix). The Bayesian reading of the bridge objective suggests ``2 sigma2 M``, but this MAP fit
            prunes harder than a marginal-likelihood RVM; measured test RMS (vectors) for nu = f * M * sigma2:
            sinc, 30 draws: f = 1: 0.0350 (5.5), f = 1/2: 0.0339 (5.9), f = 1/4: 0.0337 (6.4); the A&T-shaped
            problem of ``benchmarks/bench_rvm.py``: f = 2: 3.10° (107), 1: 2.94° (143), 1/2: 2.77° (194),
            1/4: 2.68° (278).
        bias: add a constant column that is always kept (the intercept).
        ridge, max_iter, tol, prune_tol: passed to :func:`fit_bridge`.
        device: where to fit; None: the device of ``X`` (CPU for NumPy input).
        progress: tqdm bar over the bridge iterations.

    Fitted attributes:
        relevance_ (Tensor[k] long, indices into the training X), relevance_vectors_ ([k, d]), coef_ ([k, M],
        or [k] for 1-D targets), intercept_ ([M] or scalar tensor), gamma_, nu_, sigma2_ (the noise estimate,
        when nu="auto"), n_iter_, converged_, history_.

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
        if self.nu == "auto":
            self.sigma2_ = _noise_variance(Phi, Y_t, self.ridge)
            self.nu_ = 0.5 * M * self.sigma2_
        else:
            self.nu_ = float(self.nu)
        res = fit_bridge(Phi, Y_t, self.nu_, ridge=self.ridge, max_iter=self.max_iter, tol=self.tol,
                         prune_tol=self.prune_tol, always_keep=always_keep, progress=self.progress)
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
