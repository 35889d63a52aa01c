"""Second-order linear dynamics written as a damped constant-velocity model (paper §4.1, eq. 2).

    x_hat_t = (I + A)(2 x_{t-1} - x_{t-2}) + B x_{t-1}

``fit_dynamics`` learns A and B by ridge least squares over the (x_{t-2}, x_{t-1}) -> x_t triples of every training
sequence (never across sequence boundaries) and chooses the ridge by one-step error on validation sequences.
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor, nn

from torchsil._checks import check_param, check_shape

__all__ = ["Dynamics", "fit_dynamics", "DEFAULT_LAMBDAS"]

DEFAULT_LAMBDAS = tuple(10.0 ** e for e in range(-6, 2))  # 1e-6 ... 10, relative (see fit_dynamics)


class Dynamics(nn.Module):
    """The damped second-order autoregression of paper eq. 2, with A and B as fixed buffers.

    Args:
        A: the damping / velocity-gain matrix of eq. 2. B: the position-feedback matrix of eq. 2.

    Shape:
        A, B: [m, m]. forward: x_prev [*, m], x_prev2 [*, m] -> x_hat [*, m].

    Example:
        >>> dyn = Dynamics(torch.zeros(2, 2), torch.zeros(2, 2))  # constant velocity
        >>> dyn(torch.tensor([[2.0, 1.0]]), torch.tensor([[1.0, 1.0]]))
        tensor([[3., 1.]])
    """

    A: Tensor
    B: Tensor

    def __init__(self, A: Tensor, B: Tensor):
        super().__init__()
        dims = check_shape(A, "A", ["m", "m"])
        check_shape(B, "B", [dims["m"], dims["m"]])
        if not A.is_floating_point() or B.dtype != A.dtype:
            raise TypeError(f"'A' and 'B' must share one floating dtype, got {A.dtype} and {B.dtype} instead")
        self.register_buffer("A", A.detach().clone())
        self.register_buffer("B", B.detach().clone())

    @property
    def dim(self) -> int:
        """m, the pose dimension."""
        return self.A.shape[0]

    def forward(self, x_prev: Tensor, x_prev2: Tensor) -> Tensor:
        """One prediction ``x_hat_t = (I + A)(2 x_{t-1} - x_{t-2}) + B x_{t-1}`` (paper eq. 2).

        Args:
            x_prev: x_{t-1}. x_prev2: x_{t-2}.

        Returns:
            x_hat_t, in the dtype of the buffers.

        Shape:
            [*, m], [*, m] -> [*, m].
        """
        m = self.dim
        check_shape(x_prev, "x_prev", ["*", m])
        check_shape(x_prev2, "x_prev2", ["*", m])
        for name, t in (("x_prev", x_prev), ("x_prev2", x_prev2)):
            if t.dtype != self.A.dtype:
                raise TypeError(f"'{name}' must have the model's dtype {self.A.dtype}, got {t.dtype} instead")
        u = 2.0 * x_prev - x_prev2  # [*, m] constant-velocity extrapolation
        return u + u @ self.A.T + x_prev @ self.B.T

    def companion(self) -> Tensor:
        """The companion matrix of the state (x_t, x_{t-1}): ``[[2(I+A)+B, -(I+A)], [I, 0]]`` [2m, 2m]."""
        m = self.dim
        eye = torch.eye(m, dtype=self.A.dtype, device=self.A.device)
        top = torch.cat([2.0 * (eye + self.A) + self.B, -(eye + self.A)], 1)
        bottom = torch.cat([eye, torch.zeros_like(eye)], 1)
        return torch.cat([top, bottom], 0)

    def companion_spectral_radius(self) -> float:
        """max |eigenvalue| of :meth:`companion`: < 1 means every rollout decays (stable); A = B = 0 gives 1."""
        return float(torch.linalg.eigvals(self.companion().to(torch.float64)).abs().max())

    def rollout(self, x0: Tensor, x1: Tensor, steps: int) -> Tensor:
        """Run the model open loop from two given poses.

        Args:
            x0: x_{t-2}. x1: x_{t-1}. steps: how many predictions (>= 0).

        Returns:
            x_hat_t, ..., x_hat_{t+steps-1}, each from the previous two predictions.

        Shape:
            x0, x1: [*, m] -> [*, steps, m] (an unbatched [m] start gives [steps, m]).
        """
        m = self.dim
        check_shape(x0, "x0", ["*", m])
        check_shape(x1, "x1", ["*", m])
        check_param("steps", steps, kind=int, low=0)
        out = []
        a, b = x0, x1
        for _ in range(steps):
            a, b = b, self(b, a)
            out.append(b)
        if not out:
            return x1.new_zeros(*x1.shape[:-1], 0, m)
        return torch.stack(out, dim=-2)

    def extra_repr(self) -> str:
        return f"m={self.dim}"


def _triples(seqs: Sequence[Tensor]) -> tuple[Tensor, Tensor, Tensor]:
    """(x_{t-2}, x_{t-1}, x_t) stacked over t = 2..T-1 of every sequence, never across two sequences."""
    x2 = torch.cat([s[:-2] for s in seqs], 0)
    x1 = torch.cat([s[1:-1] for s in seqs], 0)
    x0 = torch.cat([s[2:] for s in seqs], 0)
    return x2, x1, x0


def _solve(x2: Tensor, x1: Tensor, x0: Tensor, scale: Tensor, lam: float) -> tuple[Tensor, Tensor]:
    """Ridge fit of eq. 2 in scaled coordinates y = x / scale; returns (A, B) acting on raw x (float64)."""
    y2, y1, y0 = x2 / scale, x1 / scale, x0 / scale
    u = 2.0 * y1 - y2  # [n, m]
    F = torch.cat([u, y1], 1)  # [n, 2m]
    R = y0 - u  # residual the correction A u + B y1 must explain
    n, m = u.shape
    G = F.T @ F / n + lam * torch.eye(2 * m, dtype=F.dtype, device=F.device)
    W = torch.linalg.solve(G, F.T @ R / n)  # [2m, m]
    A_s, B_s = W[:m].T, W[m:].T  # act on scaled coordinates
    # y = S^-1 x  =>  A = S A_s S^-1, B = S B_s S^-1
    A = scale[:, None] * A_s / scale[None, :]
    B = scale[:, None] * B_s / scale[None, :]
    return A, B


def _errors(dyn: Dynamics, seqs: Sequence[Tensor], horizon: int) -> tuple[float, float]:
    """(one-step RMS, horizon-step RMS) over every start within the sequences (degrees when x is)."""
    one_sq, one_n, far_sq, far_n = 0.0, 0, 0.0, 0
    for s in seqs:
        T = s.shape[0]
        if T >= 3:
            e = dyn(s[1:-1], s[:-2]) - s[2:]
            one_sq += float((e * e).sum())
            one_n += e.numel()
        if T >= horizon + 2:
            starts = T - horizon - 1  # x0 = s[i], x1 = s[i+1], prediction k lands on s[i+1+k]
            roll = dyn.rollout(s[:starts], s[1:starts + 1], horizon)  # [starts, horizon, m]
            e = roll[:, -1] - s[horizon + 1:horizon + 1 + starts]
            far_sq += float((e * e).sum())
            far_n += e.numel()
    return (math.sqrt(one_sq / one_n) if one_n else math.nan, math.sqrt(far_sq / far_n) if far_n else math.nan)


def fit_dynamics(sequences: Sequence[Tensor], lam: float | Sequence[float] = DEFAULT_LAMBDAS, *,
                 validation: Sequence[Tensor] | None = None, standardize: bool = True,
                 horizon: int = 10) -> tuple[Dynamics, dict]:
    """Learn A, B of paper eq. 2 by regularised least squares (paper §4.1).

    Minimises ``(1/n) sum_t ||y_t - y_hat_t||^2 + lam (||A_s||_F^2 + ||B_s||_F^2)`` over the n triples of all
    sequences, where ``y = x / scale`` are the poses divided per dimension by their RMS deviation about the
    training mean (1 for constant dimensions), and A_s, B_s act on y. The returned A = S A_s S^-1 and
    B = S B_s S^-1 act on raw x, so the model is exactly eq. 2; the scaling (no centring, which eq. 2 could not
    undo) only makes the ridge weigh every dimension alike whatever its units. ``lam`` is relative: the data
    term is a mean per triple. ``standardize=False`` fits on raw x.

    Choosing lam when several are given: on ``validation`` (or, without it, by leave-one-sequence-out over the
    training sequences), keep the lam with the lowest one-step RMS among the stable ones (companion spectral
    radius < 1); if none is stable, the one with the smallest radius. Then refit on all training sequences.

    Args:
        sequences: training pose sequences (each at least 3 frames long contributes T - 2 triples).
        lam: one relative ridge or a grid of them (default: 1e-6 ... 10, log spaced).
        validation: held-out sequences for choosing lam.
        standardize: fit in per-dimension scaled coordinates (see above).
        horizon: the multi-step error reported besides the one-step error (default 10 steps).

    Returns:
        (Dynamics in the dtype and on the device of the sequences, info) with info keys ``lam`` (chosen),
        ``spectral_radius``, ``train_rms`` (one-step, on the training triples), ``n_triples``, ``scale`` [m],
        ``table``: one dict per lam (``lam``, ``val_rms``, ``val_rms_10`` (horizon steps), ``spectral_radius``)
        and ``selection`` ("single", "validation" or "leave-one-sequence-out").

    Shape:
        sequences: list of [T_i, m]; validation: list of [T_j, m].
    """
    if isinstance(sequences, Tensor) or not isinstance(sequences, Sequence) or len(sequences) == 0:
        raise TypeError("'sequences' must be a non-empty list of [T, m] tensors")
    m = check_shape(sequences[0], "sequences[0]", ["T", "m"])["m"]
    for i, s in enumerate(sequences):
        check_shape(s, f"sequences[{i}]", ["T", m])
        if not s.is_floating_point():
            raise TypeError(f"'sequences[{i}]' must be floating point, got {s.dtype} instead")
    lams = [lam] if isinstance(lam, (int, float)) else list(lam)
    if not lams:
        raise ValueError("'lam' must be a float or a non-empty sequence of floats, got an empty sequence")
    for v in lams:
        check_param("lam", v, kind=(int, float), low=0.0)
    check_param("horizon", horizon, kind=int, low=1)
    check_param("standardize", standardize, kind=bool)
    if validation is not None:
        if isinstance(validation, Tensor) or not isinstance(validation, Sequence) or len(validation) == 0:
            raise TypeError("'validation' must be None or a non-empty list of [T, m] tensors")
        for i, s in enumerate(validation):
            check_shape(s, f"validation[{i}]", ["T", m])
    dtype, device = sequences[0].dtype, sequences[0].device
    seqs = [s.to(device=device, dtype=torch.float64) for s in sequences if s.shape[0] >= 3]
    if not seqs:
        raise ValueError("'sequences' must contain at least one sequence of 3 or more frames")

    x2, x1, x0 = _triples(seqs)
    if standardize:
        allx = torch.cat([s for s in seqs], 0)
        scale = allx.std(0, unbiased=False)
        scale = torch.where(scale > 1e-8 * scale.max().clamp_min(1e-300), scale, torch.ones_like(scale))
    else:
        scale = torch.ones(m, dtype=torch.float64, device=device)

    def fit_on(sub: list[Tensor], value: float) -> Dynamics:
        a, b, c = _triples(sub)
        A, B = _solve(a, b, c, scale, value)
        return Dynamics(A, B)

    table: list[dict] = []
    if len(lams) == 1:
        chosen, selection = float(lams[0]), "single"
    else:
        if validation is not None:
            folds = [(seqs, [v.to(device=device, dtype=torch.float64) for v in validation])]
            selection = "validation"
        elif len(seqs) >= 2:
            folds = [(seqs[:i] + seqs[i + 1:], [seqs[i]]) for i in range(len(seqs))]
            selection = "leave-one-sequence-out"
        else:
            raise ValueError("'validation' must be given when several 'lam' are tried on a single training sequence")
        for value in lams:
            one, far, rad = [], [], []
            for train, val in folds:
                dyn = fit_on(train, float(value))
                e1, e10 = _errors(dyn, val, horizon)
                one.append(e1)
                far.append(e10)
                rad.append(dyn.companion_spectral_radius())
            table.append(dict(lam=float(value), val_rms=sum(one) / len(one), val_rms_10=sum(far) / len(far),
                              spectral_radius=max(rad)))
        stable = [r for r in table if r["spectral_radius"] < 1.0 and math.isfinite(r["val_rms"])]
        best = (min(stable, key=lambda r: r["val_rms"]) if stable
                else min(table, key=lambda r: r["spectral_radius"]))
        chosen = best["lam"]

    A, B = _solve(x2, x1, x0, scale, chosen)
    dyn64 = Dynamics(A, B)
    train_rms, _ = _errors(dyn64, seqs, horizon)
    info = dict(lam=chosen, spectral_radius=dyn64.companion_spectral_radius(), train_rms=train_rms,
                n_triples=int(x0.shape[0]), scale=scale.to(dtype), table=table, selection=selection)
    return Dynamics(A.to(dtype), B.to(dtype)), info
