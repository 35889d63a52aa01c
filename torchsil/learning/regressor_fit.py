"""Training the sparse kernel correction model (METHOD.md §4, paper §4.2-4.3).

- :func:`make_training_pairs`: ((x_hat, z) -> x) examples: dynamics predictions from the true previous poses,
  Gaussian samples around every training state (local scatter + extra variance along the trajectory tangent),
  and optionally the tracker's own closed-loop predictions (METHOD.md §8, "closed-loop drift").
- :func:`kernel_design`: the candidate centres and their log-activations on the training pairs, for one kernel
  width: what every fit of a cross-validation grid over ν and C on those pairs shares (:class:`KernelDesign`);
- :func:`fit_regressor`: the design matrix [phi(all candidates), x_hat, 1] and the bridge trainer (fig. 4),
  giving a :class:`~torchsil.learning.regressor.SparseKernelRegressor`.
- :func:`kernel_widths_from_data`: starting kernel widths from nearest-neighbour distances (METHOD.md §8).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape
from torchsil.learning.bridge import BridgeResult, fit_bridge
from torchsil.learning.dynamics import Dynamics
from torchsil.learning.kernels import squared_distances
from torchsil.learning.regressor import SparseKernelRegressor, kernel_basis, kernel_log_activity

__all__ = ["make_training_pairs", "KernelDesign", "kernel_design", "fit_regressor", "kernel_widths_from_data",
           "local_scatter_neighbours", "trajectory_tangents"]


def _check_seq_list(seqs, name: str, width: str | int) -> list[Tensor]:
    """A non-empty list of floating [T_i, width] tensors; a symbolic width must agree across the list."""
    if isinstance(seqs, Tensor) or not isinstance(seqs, Sequence) or len(seqs) == 0:
        raise TypeError(f"'{name}' must be a non-empty list of [T, {width}] tensors")
    w = width
    for i, s in enumerate(seqs):
        check_shape(s, f"{name}[{i}]", ["T", w])
        w = s.shape[1]  # later entries must match the first
        if not s.is_floating_point():
            raise TypeError(f"'{name}[{i}]' must be floating point, got {s.dtype} instead")
    return list(seqs)


def trajectory_tangents(x_seqs: Sequence[Tensor]) -> Tensor:
    """Per-frame velocity along each trajectory: (x_{t+1} - x_{t-1}) / 2, one-sided at the ends, 0 for T = 1.

    Args:
        x_seqs: pose sequences.

    Returns:
        the tangents of all frames, concatenated in sequence order.

    Shape:
        list of [T_i, m] -> [sum T_i, m].
    """
    x_seqs = _check_seq_list(x_seqs, "x_seqs", "m")
    out = []
    for s in x_seqs:
        if s.shape[0] < 2:
            out.append(torch.zeros_like(s))
            continue
        t = torch.empty_like(s)
        t[1:-1] = 0.5 * (s[2:] - s[:-2])
        t[0] = s[1] - s[0]
        t[-1] = s[-1] - s[-2]
        out.append(t)
    return torch.cat(out, 0)


def local_scatter_neighbours(x: Tensor, k: int, chunk: int = 128) -> Tensor:
    """Indices of the k nearest other training states of every state (Euclidean; the state itself excluded).

    Args:
        x: states. k: neighbours per state (clipped to N - 1). chunk: rows per distance block (memory; small
            blocks also avoid the page faults of large temporaries: 128 rows took 2-3x less CPU than 2048).

    Returns:
        neighbour indices.

    Shape:
        x [N, m] -> [N, min(k, N - 1)] long.
    """
    n = check_shape(x, "x", ["N", "m"])["N"]
    check_param("k", k, kind=int, low=1)
    check_param("chunk", chunk, kind=int, low=1)
    k = min(k, n - 1)
    out = []
    for a in range(0, n, chunk):
        xa = x[a:a + chunk]
        d2 = squared_distances(xa, x)  # [c, N]
        rows = torch.arange(a, a + xa.shape[0], device=x.device)
        d2[rows - a, rows] = math.inf
        out.append(d2.topk(k, dim=1, largest=False).indices)
    return torch.cat(out, 0) if out else torch.zeros(0, k, dtype=torch.long, device=x.device)


def make_training_pairs(x_seqs: Sequence[Tensor], z_seqs: Sequence[Tensor], dynamics: Dynamics, *,
                        n_jitter: int = 1, jitter_scale: float = 1.0, tangent_scale: float = 2.0,
                        n_neighbors: int = 16, seed: int = 0,
                        extra_x_hat: Sequence[Tensor] | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Training pairs ((x_hat, z) -> x) for the correction model (METHOD.md §4, paper §4.3).

    1. Dynamics predictions: x_hat_t = dynamics(x_{t-1}, x_{t-2}) from the true poses, t = 2..T-1 of each
       sequence, paired with (z_t, x_t).
    2. ``n_jitter`` artificial samples around every training state x_i (all frames), paired with (z_i, x_i)::

           x_hat = x_i + jitter_scale * sum_k e_k (x_{n_k} - mean_n) / sqrt(K) + tangent_scale * e_0 tau_i

       with e ~ N(0, 1), n_k the K = ``n_neighbors`` nearest training states of x_i (any sequence) and
       tau_i = (x_{i+1} - x_{i-1}) / 2 the trajectory tangent. So x_hat ~ N(x_i, Sigma_i) with
       ``Sigma_i = jitter_scale^2 * LocalCov_i + tangent_scale^2 * tau_i tau_i^T``: the local scatter of the
       training examples plus a standard deviation of ``tangent_scale`` frames of motion along the trajectory,
       so that phase lag is seen and corrected.
    3. ``extra_x_hat``: further inputs aligned with ``x_seqs`` (e.g. the closed-loop tracker's own predictions on
       the training sequences, METHOD.md §8), paired with (z_t, x_t); rows with non-finite values are skipped.

    Args:
        x_seqs: true pose sequences. z_seqs: their descriptors (same T each). dynamics: the eq. 2 model.
        n_jitter: jittered copies per state (0: none). jitter_scale, tangent_scale: see above (>= 0).
        n_neighbors: K of the local scatter. seed: the jitter's random generator.
        extra_x_hat: optional list like ``x_seqs``.

    Returns:
        (x_hat, z, x), concatenated in the order 1, 2 (copy by copy), 3, in the dtype and device of ``x_seqs``.

    Shape:
        x_seqs: list of [T_i, m], z_seqs: list of [T_i, d] -> x_hat [N, m], z [N, d], x [N, m].
    """
    x_seqs = _check_seq_list(x_seqs, "x_seqs", "m")
    z_seqs = _check_seq_list(z_seqs, "z_seqs", "d")
    if len(z_seqs) != len(x_seqs):
        raise ValueError(f"'z_seqs' must hold one sequence per x sequence ({len(x_seqs)}), got {len(z_seqs)} instead")
    m, d = x_seqs[0].shape[1], z_seqs[0].shape[1]
    for i, (xs, zs) in enumerate(zip(x_seqs, z_seqs)):
        check_shape(xs, f"x_seqs[{i}]", ["T", m])
        check_shape(zs, f"z_seqs[{i}]", [xs.shape[0], d])
    if not isinstance(dynamics, Dynamics):
        raise TypeError(f"'dynamics' must be a torchsil.learning.dynamics.Dynamics, got {type(dynamics).__name__} instead")
    if dynamics.dim != m:
        raise ValueError(f"'dynamics' must act on m = {m} dimensions, got m = {dynamics.dim} instead")
    check_param("n_jitter", n_jitter, kind=int, low=0)
    check_param("jitter_scale", jitter_scale, kind=(int, float), low=0.0)
    check_param("tangent_scale", tangent_scale, kind=(int, float), low=0.0)
    check_param("n_neighbors", n_neighbors, kind=int, low=1)
    check_param("seed", seed, kind=int)
    dtype, device = x_seqs[0].dtype, x_seqs[0].device
    x_seqs = [s.to(device=device, dtype=dtype) for s in x_seqs]
    z_seqs = [s.to(device=device, dtype=dtype) for s in z_seqs]

    xh_parts, z_parts, x_parts = [], [], []
    dyn = Dynamics(dynamics.A.to(device=device, dtype=dtype), dynamics.B.to(device=device, dtype=dtype))  # a copy:
    # Module.to would convert the caller's model in place
    for xs, zs in zip(x_seqs, z_seqs):  # 1. dynamics predictions from the true previous poses
        if xs.shape[0] >= 3:
            with torch.no_grad():
                xh_parts.append(dyn(xs[1:-1], xs[:-2]))
            z_parts.append(zs[2:])
            x_parts.append(xs[2:])

    X = torch.cat(x_seqs, 0)  # [N0, m]
    Z = torch.cat(z_seqs, 0)  # [N0, d]
    if n_jitter > 0:  # 2. local scatter + tangent jitter
        n0 = X.shape[0]
        tau = trajectory_tangents(x_seqs)  # [N0, m]
        gen = torch.Generator(device="cpu").manual_seed(seed)
        if n0 > 1 and jitter_scale > 0:
            nb = local_scatter_neighbours(X, n_neighbors)  # [N0, K]
            dev = X[nb] - X[nb].mean(1, keepdim=True)  # [N0, K, m] centred neighbour scatter
        else:
            dev = X.new_zeros(n0, 1, m)
        K = dev.shape[1]
        for _ in range(n_jitter):
            e = torch.randn(n0, K, generator=gen, dtype=torch.float64).to(device=device, dtype=dtype)
            e0 = torch.randn(n0, 1, generator=gen, dtype=torch.float64).to(device=device, dtype=dtype)
            local = (e[:, :, None] * dev).sum(1) / math.sqrt(K)  # [N0, m] ~ N(0, LocalCov)
            xh_parts.append(X + jitter_scale * local + tangent_scale * e0 * tau)
            z_parts.append(Z)
            x_parts.append(X)

    if extra_x_hat is not None:  # 3. e.g. the closed-loop tracker's own predictions
        extra = _check_seq_list(extra_x_hat, "extra_x_hat", m)
        if len(extra) != len(x_seqs):
            raise ValueError(f"'extra_x_hat' must hold one sequence per x sequence ({len(x_seqs)}), "
                             f"got {len(extra)} instead")
        for i, (eh, xs, zs) in enumerate(zip(extra, x_seqs, z_seqs)):
            check_shape(eh, f"extra_x_hat[{i}]", [xs.shape[0], m])
            eh = eh.to(device=device, dtype=dtype)
            ok = torch.isfinite(eh).all(1)
            xh_parts.append(eh[ok])
            z_parts.append(zs[ok])
            x_parts.append(xs[ok])

    if not xh_parts:
        raise ValueError("no training pairs: the sequences are shorter than 3 frames and n_jitter = 0")
    return torch.cat(xh_parts, 0), torch.cat(z_parts, 0), torch.cat(x_parts, 0)


def _nn_sq_dist(v: Tensor, chunk: int = 2048) -> Tensor:
    """Squared distance of each row to its nearest *distinct* other row (duplicates ignored), [N]."""
    n = v.shape[0]
    scale = float((v * v).sum(1).max()) if n else 0.0
    out = []
    for a in range(0, n, chunk):
        d2 = squared_distances(v[a:a + chunk], v)  # [c, N]
        d2 = torch.where(d2 <= 1e-12 * max(scale, 1e-300), torch.full_like(d2, math.inf), d2)
        out.append(d2.min(1).values)
    return torch.cat(out, 0)


def kernel_widths_from_data(x: Tensor, z: Tensor) -> tuple[float, float]:
    """Starting kernel widths from nearest-neighbour distances (METHOD.md §8), one per space.

    ``beta = 1 / median_i min_{j: v_j != v_i} ||v_i - v_j||^2``: the kernel of a training example falls to
    e^-1 at the typical spacing of the training set, so neighbouring kernels overlap and the basis covers the
    data without averaging over far-away (e.g. wrong-heading) examples, as the median pairwise distance would.
    These are *starting* values for a cross-validation grid (paper: tolerance ~2x on beta_x, ~4x on beta_z),
    which is the caller's job, and the grid should be wide: the x-kernel must also span the training jitter
    (the typical |x_hat - x|) and yet separate the ambiguous branches. On a densely sampled trajectory the
    nearest neighbour is the next frame, and in ``tests/learning/test_regressor_fit.py`` (a curve sampled
    every 0.03 rad) this rule gave beta_x ~ 100 where ~0.002 was needed to correct a 2-frame lag.

    Args:
        x: training states. z: training observations (same N).

    Returns:
        (beta_x, beta_z) as Python floats; inf where every row is identical.

    Shape:
        x [N, m], z [N, d], N >= 2.
    """
    n = check_shape(x, "x", ["N", "m"])["N"]
    check_shape(z, "z", [n, "d"])
    if n < 2:
        raise ValueError(f"'x' must hold at least 2 examples, got {n} instead")
    betas = []
    for v in (x, z):
        nn_d2 = _nn_sq_dist(v.to(torch.float64))
        nn_d2 = nn_d2[torch.isfinite(nn_d2)]
        betas.append(1.0 / float(nn_d2.median()) if nn_d2.numel() else math.inf)
    return betas[0], betas[1]


def _check_kernel_inputs(x_hat: Tensor, z: Tensor, x: Tensor, beta_x: float | Tensor, beta_z: float,
                         observation_only: bool) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Training pairs x_hat [N, m], z [N, d], x [N, m] (N >= 1, x floating) and the kernel settings checked;
    x_hat and z in x's dtype and device, and β_x as a tensor (:func:`_beta_x_tensor`)."""
    dims = check_shape(x_hat, "x_hat", ["N", "m"])
    check_shape(z, "z", [dims["N"], "d"])
    check_shape(x, "x", [dims["N"], dims["m"]])
    if dims["N"] < 1:
        raise ValueError("'x_hat' must hold at least one training pair")
    if not x.is_floating_point():
        raise TypeError(f"'x' must be floating point, got {x.dtype} instead")
    check_param("observation_only", observation_only, kind=bool)
    bx = _beta_x_tensor(beta_x, dims["m"], x.dtype, x.device)
    check_param("beta_z", beta_z, kind=(int, float), low=0.0)
    return x_hat.to(device=x.device, dtype=x.dtype), z.to(device=x.device, dtype=x.dtype), x, bx


def _beta_x_tensor(beta_x: float | Tensor, m: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """The x-kernel width as a [] or [m] tensor (finite, >= 0)."""
    if isinstance(beta_x, Tensor):
        bx = beta_x.to(device=device, dtype=dtype)
        if bx.ndim == 1:
            check_shape(bx, "beta_x", [m])
        elif bx.ndim != 0:
            raise ValueError(f"'beta_x' must be a float or a [{m}] tensor, got shape {list(bx.shape)} instead")
        if bool((bx < 0).any()) or not bool(torch.isfinite(bx).all()):
            raise ValueError("'beta_x' must be finite and >= 0")
        return bx
    check_param("beta_x", beta_x, kind=(int, float), low=0.0)
    return torch.tensor(float(beta_x), dtype=dtype, device=device)


@dataclass
class KernelDesign:
    """What every fit of :func:`fit_regressor` on one set of training pairs and one kernel width shares: the
    candidate centres and their log-activations. Built by :func:`kernel_design`; pass it as ``design`` to fits
    that differ only in ``nu``, ``C``, ``normalise`` or ``rounds`` (a cross-validation grid).

    Attributes:
        pairs: the (x_hat, z, x) it was built on (a fit checks it gets the same tensors, or equal ones).
        cand: [P] long, row indices of the candidate centres in the pairs. x_c [P, m], z_c [P, d]: the centres.
        log_phi: [N, P] log-activations of every pair against every candidate.
        beta_x: [] or [m]; beta_z, observation_only, centres, seed: the settings it was built with.
        grams: round 0's ``Phi^T Phi`` (float64) per ``(learned C, normalise, linear_z)``, filled by the first fit that
            needs it (the design matrix of round 0 depends on nothing else).
    """

    pairs: tuple[Tensor, Tensor, Tensor]
    cand: Tensor
    x_c: Tensor
    z_c: Tensor
    log_phi: Tensor
    beta_x: Tensor
    beta_z: float
    observation_only: bool
    centres: str | int
    seed: int
    grams: dict = field(default_factory=dict)

    def check_matches(self, x_hat: Tensor, z: Tensor, x: Tensor, *, beta_x: Tensor, beta_z: float,
                      observation_only: bool, centres: str | int, seed: int) -> None:
        """Raise ValueError when these pairs or settings are not the ones the design was built with."""
        same_pairs = all(a is b or (a.shape == b.shape and bool(torch.equal(a, b)))
                         for a, b in zip(self.pairs, (x_hat, z, x)))
        if not same_pairs:
            raise ValueError("'design' was built on other training pairs than these (x_hat, z, x)")
        bx = beta_x.to(self.beta_x)
        if bx.shape != self.beta_x.shape or not bool(torch.equal(bx, self.beta_x)):
            raise ValueError("'design' was built with another beta_x")
        mismatch = {k: (v, w) for k, v, w in (("beta_z", float(beta_z), self.beta_z),
                                              ("observation_only", observation_only, self.observation_only),
                                              ("centres", centres, self.centres), ("seed", seed, self.seed)) if v != w}
        if mismatch:
            k, (v, w) = next(iter(mismatch.items()))
            raise ValueError(f"'design' was built with {k}={w!r}, not {v!r}")


def kernel_design(x_hat: Tensor, z: Tensor, x: Tensor, *, beta_x: float | Tensor, beta_z: float,
                  observation_only: bool = False, centres: str | int = "training", seed: int = 0) -> KernelDesign:
    """The candidate centres of :func:`fit_regressor` and their log-activations on the pairs (arguments as
    there): the distinct training examples (x_i, z_i) (distinct z_i only when ``observation_only``), all of them
    or a seeded random subset of ``centres`` of them.

    Shape:
        x_hat [N, m], z [N, d], x [N, m]; the design's log_phi [N, P].
    """
    x_hat, z, x, bx = _check_kernel_inputs(x_hat, z, x, beta_x, beta_z, observation_only)
    n, m = x.shape
    dtype, device = x.dtype, x.device
    if isinstance(centres, str):
        check_param("centres", centres, choices=("training",))
    else:
        check_param("centres", centres, kind=int, low=1)
    check_param("seed", seed, kind=int)
    bz = torch.tensor(float(beta_z), dtype=dtype, device=device)
    key = z if observation_only else torch.cat([x, z], 1)
    _, inverse = torch.unique(key, dim=0, return_inverse=True)
    first = torch.full((int(inverse.max()) + 1,), n, dtype=torch.long, device=device)
    first = first.scatter_reduce(0, inverse, torch.arange(n, device=device), reduce="amin")  # [U]
    cand = first.sort().values
    if not isinstance(centres, str) and centres < cand.numel():
        gen = torch.Generator(device="cpu").manual_seed(seed)
        pick = torch.randperm(cand.numel(), generator=gen)[:centres].to(device)
        cand = cand[pick.sort().values]
    x_c, z_c = x[cand], z[cand]  # [P, m], [P, d]
    log_phi = kernel_log_activity(x_hat, z, x_c, z_c, bx, bz, observation_only)  # [N, P]
    return KernelDesign(pairs=(x_hat, z, x), cand=cand, x_c=x_c, z_c=z_c, log_phi=log_phi, beta_x=bx,
                        beta_z=float(beta_z), observation_only=observation_only, centres=centres, seed=seed)


def fit_regressor(x_hat: Tensor, z: Tensor, x: Tensor, *, beta_x: float | Tensor, beta_z: float, nu: float,
                  C: str | float = "learned", observation_only: bool = False, centres: str | int = "training",
                  seed: int = 0, ridge: float = 1e-3, max_iter: int = 50, tol: float = 1e-4,
                  prune_tol: float = 1e-4, normalise: bool = False, rounds: int = 1,
                  linear_z: bool = False, design: "KernelDesign | None" = None, progress: bool = False
                  ) -> tuple[SparseKernelRegressor, dict]:
    """Fit ``x = C x_hat + D phi(x_hat, z) (+ L z) + bias`` (paper eqs. 3-4) with the bridge RVM trainer (fig. 4).

    Candidate basis centres are the distinct training examples (x_i, z_i) (the true state and its observation;
    distinct z_i only when observation_only), all of them or a seeded random subset of ``centres`` of them.
    The design matrix is ``[phi(x_hat, z; all candidates), x_hat (learned C only), z - mean z (linear_z only), 1]``;
    the x_hat, z and constant columns are always kept (with the fixed relative ridge), the kernel columns are pruned
    by the bridges.

    Args:
        x_hat, z, x: training pairs (see :func:`make_training_pairs`).
        beta_x: x-kernel width, scalar or per-dimension [m]. beta_z: z-kernel width.
        nu: the bridge prior strength (squared state units; ~ 2 sigma^2 m for residual sigma per angle).
        C: "learned" (full regularised C), "identity" (s = 1, a differential update) or a float s in [0, 1]
            (C = s I: fits the residual x - s x_hat).
        observation_only: the paper's pure observation regressor (C = 0, K_x == 1).
        centres: "training" (all distinct examples) or the most candidates to draw.
        seed: the subset draw. ridge, max_iter, tol, prune_tol, progress: passed to :func:`fit_bridge`.
        normalise: regress on normalised activations phi / sum phi (:func:`torchsil.learning.regressor.kernel_basis`).
            The bridge selects the relevance set on the basis normalised over the candidates of its round (see
            ``rounds``); the weights are then refitted (ridge, same relative ``ridge``) on the basis normalised
            over the kept set, which is what the module evaluates.
        rounds: with ``normalise``, the most bridge fits: round 0 on the basis normalised over all candidates,
            each later one on the basis renormalised over the previous round's survivors, until a round keeps
            every column it was offered (a fixed point: the bridge on the module's own basis prunes nothing) or
            ``rounds`` ran. 1 (the default): round 0 only. Why more: a column pruned in round 0 leaves its
            responsibility unclaimed there (the basis no longer sums to 1), while the module hands it to the
            neighbours; measured on the default data (``docs/studies/rvm_benchmark.md``) the fixed point keeps 1-7 %
            fewer vectors at about the same selection error, after 2-3 rounds.
        linear_z: also fit the linear observation term L z (always kept; the module's ``L``). It takes the part
            of the map that is linear in z off the kernels, so the bridge keeps fewer of them at the same error:
            on the default data's observation-only RVM 231 of 1,000 at 7.73° test error, against 343 at 7.82°
            without (``docs/studies/rvm_benchmark.md``).
        design: the :func:`kernel_design` of these pairs and kernel widths, when fits that differ only in ``nu``,
            ``C``, ``normalise``, ``rounds`` or ``linear_z`` share it (it then also keeps round 0's Gram matrix for the
            next fit of the same C form); checked against the arguments. ``None``: built here. The result is the same
            either way.

    Returns:
        (module, info) with info keys ``n_candidates``, ``n_relevance``, ``history`` (bridge iterations of every
        round, each with its ``round``), ``rounds`` (per round: ``round``, ``n_offered``, ``n_kept``),
        ``train_rms`` (RMS of module(x_hat, z) - x over all pairs and dimensions), ``n_iter`` (over all rounds),
        ``converged`` (of the last round), ``C_mode``, ``beta_x``, ``beta_z``, ``nu``, ``linear_z``.

    Shape:
        x_hat [N, m], z [N, d], x [N, m].
    """
    x_hat, z, x, bx = _check_kernel_inputs(x_hat, z, x, beta_x, beta_z, observation_only)
    n, m = x.shape
    dtype, device = x.dtype, x.device
    bz = torch.tensor(float(beta_z), dtype=dtype, device=device)
    _check_fit_settings(nu, C, normalise, rounds, linear_z)
    shared = design is not None  # a caller's design: keep round 0's Gram matrix in it for the next fit
    if not shared:
        design = kernel_design(x_hat, z, x, beta_x=bx, beta_z=beta_z, observation_only=observation_only,
                               centres=centres, seed=seed)
    else:
        design.check_matches(x_hat, z, x, beta_x=bx, beta_z=beta_z, observation_only=observation_only,
                             centres=centres, seed=seed)
    P, x_c, z_c, log_phi = design.cand.numel(), design.x_c, design.z_c, design.log_phi  # log_phi [N, P]
    s, c_mode, learned = _c_form(C, observation_only)
    z_mean = z.mean(0) if linear_z else z.new_zeros(z.shape[1])  # [d]: centred columns keep the Gram well scaled
    ones = torch.ones(n, 1, dtype=dtype, device=device)
    extra_cols = ([x_hat] if learned else []) + ([z - z_mean] if linear_z else []) + [ones]
    target = x - s * x_hat if s != 0.0 else x
    fit = _bridge_rounds(design, extra_cols, target, nu, rounds=rounds if normalise else 1, normalise=normalise,
                         gram_key=(learned, normalise, linear_z) if shared else None, ridge=ridge, max_iter=max_iter,
                         tol=tol, prune_tol=prune_tol, progress=progress)
    kept, res, k = fit.kept, fit.result, fit.n_offered
    W = res.weights  # [k', m] (k' = kept kernels + the always-kept columns), rows in res.keep order
    if normalise and kept.numel() > 0:  # refit (ridge) on the basis the module evaluates: normalised over the kept set
        W = _refit_normalised(log_phi[:, kept], extra_cols, target, ridge).to(dtype)
    if not bool(torch.isfinite(W).all()):
        raise FloatingPointError(
            f"fit_regressor: the bridge weights are not finite (beta_x={float(bx.mean()):.3g}, "
            f"beta_z={float(beta_z):.3g}, nu={float(nu):.3g}): the kernels are too narrow for the data; widen them "
            f"(smaller beta)")
    D, Cmat, L, bias = _split_weights(W, res.keep, k, n_cols=k + sum(int(c.shape[1]) for c in extra_cols), m=m,
                                      d=z.shape[1], learned=learned, s=s, z_mean=z_mean if linear_z else None)
    module = SparseKernelRegressor(x_c[kept], z_c[kept], D, Cmat, bias, bx, bz, observation_only=observation_only,
                                   normalise=normalise, L=L)
    with torch.no_grad():  # module(x_hat, z), from the log-activations at hand (the same formula, paper eq. 3)
        pred = kernel_basis(log_phi[:, kept], normalise) @ D.T + z @ module.L.T + bias
        if not observation_only:
            pred = pred + x_hat @ Cmat.T
    train_rms = float(((pred - x) ** 2).mean().sqrt())
    info = dict(n_candidates=P, n_relevance=module.num_relevance, history=fit.history, rounds=fit.rounds,
                train_rms=train_rms, n_iter=fit.n_iter, converged=res.converged, C_mode=c_mode,
                beta_x=bx.detach().clone(), beta_z=float(beta_z), nu=float(nu), linear_z=linear_z)
    return module, info


def _check_fit_settings(nu: float, C: str | float, normalise: bool, rounds: int, linear_z: bool) -> None:
    """:func:`fit_regressor`'s contract on the settings beyond the pairs and the kernel widths."""
    check_param("nu", nu, kind=(int, float), low=0.0)
    if isinstance(C, str):
        check_param("C", C, choices=("learned", "identity"))
    else:
        check_param("C", C, kind=(int, float), low=0.0, high=1.0)
    check_param("normalise", normalise, kind=bool)
    check_param("rounds", rounds, kind=int, low=1)
    check_param("linear_z", linear_z, kind=bool)


def _c_form(C: str | float, observation_only: bool) -> tuple[float, str, bool]:
    """The form of C: (s of a fixed C = s I, 0 when there is none or it is learned; the ``C_mode`` diagnostic;
    whether C is learned)."""
    learned = (not observation_only) and C == "learned"
    if observation_only:
        return 0.0, "zero", learned
    if learned:
        return 0.0, "learned", learned
    s = 1.0 if C == "identity" else float(C)
    return s, f"s={s:g}", learned


class _Rounds(NamedTuple):
    """The bridge rounds of :func:`fit_regressor`: the kept candidates, the last round's :class:`BridgeResult` and
    the number of kernel columns it was offered, and the diagnostics of every round."""

    kept: Tensor  # [k'] candidate indices of the kept kernel columns
    result: BridgeResult
    n_offered: int
    history: list[dict]
    rounds: list[dict]
    n_iter: int


def _bridge_rounds(design: KernelDesign, extra_cols: list[Tensor], target: Tensor, nu: float, *, rounds: int,
                   normalise: bool, gram_key: tuple | None, ridge: float, max_iter: int, tol: float,
                   prune_tol: float, progress: bool) -> _Rounds:
    """The bridge on ``[kernel basis, extra_cols]`` (the extra columns always kept), up to ``rounds`` times, each
    on the basis normalised over the columns still alive (module docstring, "Normalised kernels"), until a round
    keeps every kernel column it was offered or none is left. With ``gram_key`` (a caller's shared design),
    round 0's Gram matrix is taken from (or stored in) ``design.grams``."""
    log_phi = design.log_phi
    n, device = log_phi.shape[0], log_phi.device
    alive = torch.arange(design.cand.numel(), device=device)  # [k] candidate indices of this round's kernel columns
    round_rows, history, n_iter = [], [], 0
    for r in range(rounds):
        basis = kernel_basis(log_phi[:, alive], normalise)  # [N, k]
        Phi = torch.cat([basis] + extra_cols, 1)  # [N, k (+ m) + 1]
        k = alive.numel()
        always_keep = torch.zeros(Phi.shape[1], dtype=torch.bool, device=device)
        always_keep[k:] = True
        gram = None
        if gram_key is not None and r == 0 and Phi.shape[1] <= n:  # round 0's design matrix: the kernel and C's form
            if gram_key not in design.grams:
                F = Phi.double()
                design.grams[gram_key] = F.T @ F
                del F
            gram = design.grams[gram_key]
        res = fit_bridge(Phi, target, float(nu), ridge=ridge, max_iter=max_iter, tol=tol, prune_tol=prune_tol,
                         always_keep=always_keep, gram=gram, progress=progress)
        is_kernel = res.keep < k
        history += [dict(h, round=r) for h in res.history]
        n_iter += res.n_iter
        round_rows.append({"round": r, "n_offered": k, "n_kept": int(is_kernel.sum())})
        fixed_point = int(is_kernel.sum()) == k
        alive = alive[res.keep[is_kernel]]
        if fixed_point or alive.numel() == 0:
            break
    return _Rounds(kept=alive, result=res, n_offered=k, history=history, rounds=round_rows, n_iter=n_iter)


def _refit_normalised(log_phi_kept: Tensor, extra_cols: list[Tensor], target: Tensor, ridge: float) -> Tensor:
    """The ridge refit (float64) of the weights on the basis the module evaluates: normalised over the kept set;
    rows in the order of the bridge's ``keep`` (the kept kernels, then the always-kept columns)."""
    basis = kernel_basis(log_phi_kept, True)
    Phi_k = torch.cat([basis] + extra_cols, 1).double()  # [N, k']: same column order as res.keep
    G = Phi_k.T @ Phi_k
    G = G + ridge * torch.diag(G.diagonal().clamp_min(1e-12))
    return torch.linalg.solve(G, Phi_k.T @ target.double())


def _split_weights(W: Tensor, keep: Tensor, k: int, *, n_cols: int, m: int, d: int, learned: bool, s: float,
                   z_mean: Tensor | None) -> tuple[Tensor, Tensor, Tensor | None, Tensor]:
    """The module's D [m, p], C [m, m], L [m, d] (``None`` without the linear term) and bias [m] from the weights
    ``W`` of the kept columns ``keep`` of ``[kernels (k), x_hat (m, learned C only), z - z_mean (d), 1]``
    (``n_cols`` columns in all); a centring ``z_mean`` is folded into the bias."""
    is_kernel = keep < k
    D = W[is_kernel].T.contiguous()  # [m, p]
    bias = W[keep == n_cols - 1][0]
    first_z = k + (m if learned else 0)  # the z columns' first index in Phi
    if learned:
        rows = (keep >= k) & (keep < k + m)
        Cmat = W[rows].T.contiguous()  # rows come ascending: x_hat dimension order
    else:
        Cmat = s * torch.eye(m, dtype=W.dtype, device=W.device)
    if z_mean is not None:
        L = W[(keep >= first_z) & (keep < first_z + d)].T.contiguous()  # [m, d], z dimension order
        bias = bias - L @ z_mean  # the centring folded into the intercept
    else:
        L = None
    return D, Cmat, L, bias
