"""Group-sparse relevance-vector regression trained by quadratic "bridges" (paper §4.3, fig. 4).

The problem (paper §4.3, with one group per column of the design matrix)::

    minimise  E(W) = ||Y - Phi W||_F^2 + nu * sum_j log ||w_j||  (+ the fixed ridge of the always-kept rows)

where ``w_j`` (row ``j`` of ``W [P, M]``) holds the M output weights of basis function ``j``; the paper's weight
matrix is ``W^T``, so its "columns a" are our rows. The log prior switches whole basis functions in or out,
so all M outputs share one relevance set. Training is fig. 4's continuation method:

0. ridge regression; running scales ``a_scale_j = ||w_j||``;
1. replace ``nu log ||w_j||`` by the bridge ``(nu / 2) (||w_j|| / a_scale_j)^2 + const``. The factor 1/2 makes
   the gradients agree at ``||w_j|| = a_scale_j`` (both are ``nu / a_scale_j``). It is also the tangent of the
   concave function ``u -> (nu/2) log u`` at ``u = a_scale^2`` (``u = ||w||^2``), so the bridge lies above the log
   prior and touches it at the current weights: each step is a majorise-minimise step and can only lower E;
2. solve the resulting ridge problem with per-column weights ``lam_j = nu / (2 a_scale_j^2)``;
3. drop the rows that became numerically zero, update ``a_scale_j = ||w_j||``, repeat until converged.

Notes (Bayesian reading): with Gaussian noise of variance sigma^2 on each output, ``E / (2 sigma^2)`` is the
negative log posterior under the scale-invariant prior ``p(w_j) ~ ||w_j||^(-nu / (2 sigma^2))``; Tipping's
marginalised RVM prior on one weight is ``1/|w|``, so ``nu ~ 2 sigma^2`` (single output) and ``nu ~ 2 sigma^2 M``
(an M-vector group, ``||w||^-M``) are the natural scales. The penalty is invariant to rescaling any column of Phi.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape

__all__ = ["BridgeResult", "fit_bridge"]


@dataclass
class BridgeResult:
    """What :func:`fit_bridge` returns.

    Attributes:
        keep: Tensor[k] long, ascending indices of the kept columns of ``Phi`` (the relevance set).
        weights: Tensor[k, M], the weights of the kept columns, in the dtype of ``Phi``.
        n_iter: bridge iterations run (0: only the ridge initialisation).
        history: one dict per solve (iteration 0 is the ridge initialisation) with keys
            ``iteration``, ``n_kept`` (after pruning), ``objective`` (E at the new weights over the columns of
            this solve), ``objective_start`` (E at the previous weights over the same columns: the value the
            majorise-minimise step starts from, so ``objective <= objective_start``), ``change`` (relative
            change of W), ``solve`` ("cholesky", "jitter" or "lstsq") and ``form`` ("direct" or "woodbury").
        converged: True when the relative change fell below ``tol`` (or nothing was left to prune).
    """

    keep: Tensor
    weights: Tensor
    n_iter: int
    history: list[dict] = field(default_factory=list)
    converged: bool = False


def _spd_solve(A: Tensor, B: Tensor) -> tuple[Tensor, str]:
    """Solve ``A X = B`` for a symmetric positive (semi)definite ``A`` [n, n] (float64).

    Cholesky first. If it fails (possible only when the scaled system is numerically singular), retry with a
    diagonal jitter of 1e-12, 1e-9, 1e-6 times the mean diagonal; if that fails too, least squares
    (``torch.linalg.lstsq``; driver "gelsd" on CPU, "gels" on CUDA).
    """
    L, info = torch.linalg.cholesky_ex(A)
    if int(info) == 0:
        return torch.cholesky_solve(B, L), "cholesky"
    n = A.shape[0]
    eye = torch.eye(n, dtype=A.dtype, device=A.device)
    level = A.diagonal().abs().mean().clamp_min(1.0)
    for rel in (1e-12, 1e-9, 1e-6):
        L, info = torch.linalg.cholesky_ex(A + (rel * level) * eye)
        if int(info) == 0:
            return torch.cholesky_solve(B, L), "jitter"
    driver = "gelsd" if A.device.type == "cpu" else "gels"
    return torch.linalg.lstsq(A, B, driver=driver).solution, "lstsq"


class _Normal:
    """Caches ``Phi^T Phi`` and ``Phi^T Y`` (float64) for the direct form, computed for the columns alive
    when the direct form is first needed and sub-indexed afterwards (columns only ever leave)."""

    def __init__(self, F: Tensor, T: Tensor):
        self.F, self.T = F, T
        self.cols: Tensor | None = None  # [c] columns the cached Gram matrix covers, ascending
        self.G: Tensor | None = None  # [c, c]
        self.FtT: Tensor | None = None  # [c, M]
        self.last: tuple[Tensor, Tensor, Tensor] | None = None  # (active, G, FtT) of the last look-up

    def gram(self, active: Tensor) -> tuple[Tensor, Tensor]:
        last = self.last  # an iteration asks for the same columns three times (objective, solve, objective)
        if last is not None and last[0].numel() == active.numel() and bool(torch.equal(last[0], active)):
            return last[1], last[2]
        if self.cols is None or not bool(torch.isin(active, self.cols).all()):
            every = active.numel() == self.F.shape[1]  # all columns (ascending, distinct): no [N, P] copy
            Fa = self.F if every else self.F[:, active]  # [N, k]
            self.cols, self.G, self.FtT = active, Fa.T @ Fa, Fa.T @ self.T
            self.last = (active, self.G, self.FtT)
            return self.G, self.FtT
        pos = torch.searchsorted(self.cols, active)  # [k]
        G, FtT = self.G[pos][:, pos], self.FtT[pos]
        if active.numel() < 0.75 * self.cols.numel():  # shrink the cache so later look-ups stay cheap
            self.cols, self.G, self.FtT = active, G, FtT
        self.last = (active, G, FtT)
        return G, FtT

    def cached(self, active: Tensor) -> bool:
        """Whether the Gram matrix of these columns is at hand (no N k^2 product needed)."""
        return self.cols is not None and bool(torch.isin(active, self.cols).all())


def _penalised_lstsq(normal: _Normal, active: Tensor, lam: Tensor, form: str) -> tuple[Tensor, str, str]:
    """argmin_W ||T - F_a W||^2 + sum_j lam_j ||w_j||^2 over the active columns (all lam_j > 0).

    Both forms are solved in the symmetrically scaled variables ``W = S V``, ``S = diag(lam^-1/2)``, whose
    normal matrices ``S G S + I`` [k, k] (direct) and ``F S^2 F^T + I`` [N, N] (Woodbury, by the push-through
    identity ``(G + Lam)^-1 F^T = Lam^-1 F^T (F Lam^-1 F^T + I)^-1``) have every eigenvalue >= 1, so huge
    bridge weights on nearly dead columns cannot spoil the conditioning.
    """
    F, T = normal.F, normal.T
    N = F.shape[0]
    k = active.numel()
    if form == "auto":  # cheaper form by flop count; forming the Gram matrix counts once
        direct = k ** 3 / 3 + (0 if normal.cached(active) else N * k * k)
        form = "direct" if direct <= N * N * k + N ** 3 / 3 else "woodbury"
    s = lam.rsqrt()  # [k]
    if form == "direct":
        G, FtT = normal.gram(active)
        A = s[:, None] * G * s[None, :] + torch.eye(k, dtype=F.dtype, device=F.device)  # [k, k]
        V, how = _spd_solve(A, s[:, None] * FtT)  # [k, M]
        return s[:, None] * V, how, form
    Fs = F[:, active] * s[None, :]  # [N, k]
    K = Fs @ Fs.T + torch.eye(N, dtype=F.dtype, device=F.device)  # [N, N]
    U, how = _spd_solve(K, T)  # [N, M]
    return s[:, None] * (Fs.T @ U), how, form


def fit_bridge(Phi: Tensor, Y: Tensor, nu: float, *, ridge: float = 1e-3, max_iter: int = 50,
               tol: float = 1e-4, prune_tol: float = 1e-4, always_keep: Tensor | None = None,
               solver: str = "auto", gram: Tensor | None = None, progress: bool = False) -> BridgeResult:
    """Group-sparse RVM regression ``Y ~ Phi W`` by the bridge continuation method (paper fig. 4).

    Args:
        Phi: the design matrix (one column per candidate basis function).
        Y: the targets, M outputs that share one relevance set.
        nu: strength of the ``nu log ||w_j||`` prior, in units of squared error (module notes: the Bayesian
            scale is ``2 sigma^2 M``; ``KernelRVR(nu="auto")`` uses ``sigma^2 M / 2``, which predicted better).
            ``nu = 0`` returns the dense ridge solution of step 0.
        ridge: ridge of step 0, relative per column: ``lam0_j = ridge * ||Phi[:, j]||^2`` (a zero column
            gets the mean), i.e. a ridge of ``ridge`` on unit-norm columns. The ``always_keep`` columns keep
            this ridge throughout and are never bridged.
        max_iter: most bridge iterations after the ridge initialisation.
        tol: stop when ``||W_new - W_old||_F / ||W_new||_F < tol`` over the columns of that solve.
        prune_tol: after every solve (the ridge one included), drop bridged columns with
            ``||w_j|| < prune_tol * max_j ||w_j||`` (max over the bridged columns), and numerically zero ones:
            non-finite or zero weights, or a contribution ``||Phi_j|| ||w_j|| <= 1e-12 ||Y||_F``.
        always_keep: columns never pruned nor bridged (e.g. the x_hat columns of a learned C, or a bias).
        solver: "auto" (re-decided every iteration as columns leave: the direct ``[k, k]`` normal equations or
            the Woodbury ``[N, N]`` form, whichever needs fewer flops, counting the one-off ``N k^2`` of the Gram
            matrix; in effect Woodbury while ``k`` is well above ``N``), "direct" or "woodbury".
        gram: ``Phi^T Phi`` (float64), when the caller has it: fits that share one design matrix and differ in
            ``nu`` or ``Y`` (a cross-validation grid) then compute it once. Used as given (not checked against
            ``Phi``, beyond its shape); ``None``: computed here when the direct form first needs it.
        progress: show a tqdm bar over the iterations.

    Returns:
        a :class:`BridgeResult`. Everything pruned is a valid outcome: ``keep`` is empty, ``weights`` [0, M].

    Shape:
        - Phi: [N, P], Y: [N, M], always_keep: [P] bool.
        - keep: [k] long, weights: [k, M], on the device of ``Phi``; all solves run in float64 there.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> Phi = torch.randn(200, 40, generator=g, dtype=torch.float64)
        >>> Y = Phi[:, [3, 17, 29]] @ torch.randn(3, 2, generator=g, dtype=torch.float64)
        >>> fit_bridge(Phi, Y + 0.01 * torch.randn(200, 2, generator=g, dtype=torch.float64), nu=0.01).keep
        tensor([ 3, 17, 29])
    """
    always_keep = _check_inputs(Phi, Y, nu, ridge=ridge, max_iter=max_iter, tol=tol, prune_tol=prune_tol,
                                solver=solver, always_keep=always_keep)
    problem = _Problem.build(Phi, Y, float(nu), ridge, always_keep, gram)
    P = Phi.shape[1]
    active = torch.arange(P, device=Phi.device)
    W, how, form = _penalised_lstsq(problem.normal, active, problem.lam0, solver)
    obj0 = problem.objective(active, W)
    history = [dict(iteration=0, n_kept=0, objective=obj0, objective_start=math.nan, change=math.nan,
                    solve=how, form=form)]
    if problem.nu == 0.0:
        history[0]["n_kept"] = P
        return BridgeResult(keep=active, weights=W.to(Phi.dtype), n_iter=0, history=history, converged=True)
    active, W = problem.prune(active, W, prune_tol)
    history[0]["n_kept"] = int(active.numel())
    active, W, n_iter, converged = _bridge_iterations(problem, active, W, history, max_iter=max_iter, tol=tol,
                                                      prune_tol=prune_tol, solver=solver, progress=progress)
    return BridgeResult(keep=active, weights=W.to(Phi.dtype), n_iter=n_iter, history=history, converged=converged)


def _check_inputs(Phi: Tensor, Y: Tensor, nu: float, *, ridge: float, max_iter: int, tol: float, prune_tol: float,
                  solver: str, always_keep: Tensor | None) -> Tensor:
    """:func:`fit_bridge`'s argument contract; returns ``always_keep`` as a [P] bool tensor on ``Phi``'s device."""
    dims = check_shape(Phi, "Phi", ["N", "P"])
    check_shape(Y, "Y", [dims["N"], "M"])
    if not Phi.is_floating_point() or not Y.is_floating_point():
        raise TypeError(f"'Phi' and 'Y' must be floating point, got {Phi.dtype} and {Y.dtype} instead")
    if Y.device != Phi.device:
        raise ValueError(f"'Y' must be on the device of 'Phi' ({Phi.device}), got {Y.device} instead")
    check_param("nu", nu, kind=(int, float), low=0.0)
    check_param("ridge", ridge, kind=(int, float), low=0.0, low_open=True)
    check_param("max_iter", max_iter, kind=int, low=0)
    check_param("tol", tol, kind=(int, float), low=0.0)
    check_param("prune_tol", prune_tol, kind=(int, float), low=0.0, high=1.0, high_open=True)
    check_param("solver", solver, choices=("auto", "direct", "woodbury"))
    P = Phi.shape[1]
    if always_keep is None:
        return torch.zeros(P, dtype=torch.bool, device=Phi.device)
    check_shape(always_keep, "always_keep", [P])
    if always_keep.dtype != torch.bool:
        raise TypeError(f"'always_keep' must be a bool tensor, got {always_keep.dtype} instead")
    return always_keep.to(Phi.device)


@dataclass
class _Problem:
    """One :func:`fit_bridge` problem in float64: the design ``F`` [N, P] and targets ``T`` [N, M], the bridge
    strength ``nu``, the step-0 ridge ``lam0`` [P], the columns never bridged (``always_keep`` [P]), the cached
    normal equations, and the norms the objective and the pruning rule read."""

    F: Tensor
    T: Tensor
    nu: float
    lam0: Tensor
    always_keep: Tensor
    normal: _Normal
    t_sq: Tensor  # ||T||_F^2
    col_norm: Tensor  # [P] ||Phi_j||
    y_norm: float  # ||T||_F

    @classmethod
    def build(cls, Phi: Tensor, Y: Tensor, nu: float, ridge: float, always_keep: Tensor,
              gram: Tensor | None) -> "_Problem":
        """The problem of checked inputs: float64 copies (finite), the relative ridge, the caller's Gram matrix."""
        device = Phi.device
        F = Phi.to(torch.float64)
        T = Y.to(torch.float64)
        if not bool(torch.isfinite(F).all()) or not bool(torch.isfinite(T).all()):
            raise ValueError("'Phi' and 'Y' must be finite (found NaN or inf)")
        P = F.shape[1]
        col_sq = (F * F).sum(0)  # [P]
        floor = col_sq.mean() if bool((col_sq > 0).any()) else torch.ones((), dtype=F.dtype, device=device)
        lam0 = ridge * torch.where(col_sq > 0, col_sq, floor)  # [P]
        normal = _Normal(F, T)
        if gram is not None:
            check_shape(gram, "gram", [P, P])
            if gram.dtype != torch.float64 or gram.device != device:
                raise TypeError(f"'gram' must be float64 on {device}, got {gram.dtype} on {gram.device} instead")
            all_cols = torch.arange(P, device=device)
            normal.cols, normal.G, normal.FtT = all_cols, gram, F.T @ T
            normal.last = (all_cols, normal.G, normal.FtT)
        t_sq = (T * T).sum()
        return cls(F=F, T=T, nu=nu, lam0=lam0, always_keep=always_keep, normal=normal, t_sq=t_sq,
                   col_norm=col_sq.sqrt(), y_norm=float(T.norm()))

    def objective(self, active: Tensor, W: Tensor) -> float:
        """E over the given columns: residual + nu * sum log||w_j|| (bridged) + lam0 ||w_j||^2 (kept).
        The residual comes from the cached Gram matrix when it covers these columns (k^2 M instead of N k M)."""
        if active.numel() and self.normal.cached(active):
            G, FtT = self.normal.gram(active)
            rss = (self.t_sq - 2.0 * (W * FtT).sum() + (W * (G @ W)).sum()).clamp_min(0.0)
        else:
            R = self.T - self.F[:, active] @ W if active.numel() else self.T
            rss = (R * R).sum()
        norms = W.norm(dim=1)
        bridged = ~self.always_keep[active]
        value = rss + (self.lam0[active][~bridged] * norms[~bridged] ** 2).sum()
        if bridged.any():
            value = value + self.nu * torch.log(norms[bridged]).sum()
        return float(value)

    def prune(self, active: Tensor, W: Tensor, prune_tol: float) -> tuple[Tensor, Tensor]:
        """The kept columns and their weights: the numerically zero and the relatively small bridged ones dropped
        (:func:`fit_bridge`'s ``prune_tol``), the always-kept ones kept."""
        norms = W.norm(dim=1)  # [k]
        bridged = ~self.always_keep[active]
        # numerically zero: no weight, or a contribution ||Phi_j|| ||w_j|| below 1e-12 of ||Y||
        ok = torch.isfinite(norms) & (norms > 0) & (norms * self.col_norm[active] > 1e-12 * self.y_norm)
        if bridged.any():
            top = norms[bridged & ok].max() if bool((bridged & ok).any()) else norms.new_zeros(())
            ok = ok & (norms >= prune_tol * top)
        ok = ok | ~bridged
        return active[ok], W[ok]

    def anything_bridged(self, active: Tensor) -> bool:
        """Whether any of these columns is bridged (not always kept)."""
        return bool((~self.always_keep[active]).any())


def _bridge_iterations(problem: _Problem, active: Tensor, W: Tensor, history: list[dict], *, max_iter: int,
                       tol: float, prune_tol: float, solver: str, progress: bool
                       ) -> tuple[Tensor, Tensor, int, bool]:
    """Fig. 4's steps 1-3 from the pruned ridge solution until converged or ``max_iter``; one ``history`` row per
    solve appended. Returns (active, W, n_iter, converged)."""
    converged = not problem.anything_bridged(active)  # nothing left to bridge: step 0 is final
    n_iter = 0
    bar = None
    if progress and not converged:
        from tqdm.auto import tqdm
        bar = tqdm(total=max_iter, desc="bridge", leave=False)
    while not converged and n_iter < max_iter:
        n_iter += 1
        bridged = ~problem.always_keep[active]
        scale = W.norm(dim=1)  # a_scale_j = ||w_j||, > 0 after pruning
        lam = torch.where(bridged, problem.nu / (2.0 * scale * scale), problem.lam0[active])
        start = problem.objective(active, W)
        W_new, how, form = _penalised_lstsq(problem.normal, active, lam, solver)
        diff = (W_new - W).norm()
        change = float(diff / W_new.norm().clamp_min(torch.finfo(problem.F.dtype).tiny))
        obj = problem.objective(active, W_new)
        active, W = problem.prune(active, W_new, prune_tol)
        history.append(dict(iteration=n_iter, n_kept=int(active.numel()), objective=obj, objective_start=start,
                            change=change, solve=how, form=form))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(kept=int(active.numel()), change=f"{change:.1e}")
        converged = change < tol or not problem.anything_bridged(active)
    if bar is not None:
        bar.close()
    return active, W, n_iter, converged
