"""The dynamics stage of training (METHOD.md §4): paper eq. 2 fitted on the training motions, and the kernel width
scales that the regressors' cross-validation grids multiply.

``fit_dynamics_stage``  A, B of eq. 2 (λ by validation) → :class:`DynamicsFit`
``reference_widths``    β_x0 from the dynamics' one-step errors, β_z0 from the descriptors → :class:`KernelWidths`
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from torchsil.learning.dynamics import DEFAULT_LAMBDAS, Dynamics, fit_dynamics
from torchsil.training.config import TrainConfig, check_config
from torchsil.training.data import Features

__all__ = ["DynamicsFit", "KernelWidths", "fit_dynamics_stage", "reference_widths"]


@dataclass(frozen=True)
class DynamicsFit:
    """The dynamics and :func:`fit_dynamics`' diagnostics (``lam``, ``spectral_radius``, ``table``, ...)."""

    dynamics: Dynamics
    info: dict


class KernelWidths(NamedTuple):
    """The kernel width scales β_x0 (x-kernel) and β_z0 (z-kernel) of :func:`reference_widths`."""

    beta_x0: float
    beta_z0: float


def fit_dynamics_stage(config: TrainConfig, features: Features) -> DynamicsFit:
    """Fit the dynamics on the training sequences, λ from ``config.dynamics_lams`` chosen on the validation one."""
    check_config(config)
    lam = list(config.dynamics_lams) if config.dynamics_lams is not None else DEFAULT_LAMBDAS
    dynamics, info = fit_dynamics(features.xs_train, lam=lam, validation=[features.x_val])
    return DynamicsFit(dynamics=dynamics.to(torch.device(config.device)), info=info)


def reference_widths(x_seqs: Sequence[Tensor], z: Tensor, dynamics: Dynamics, *, seed: int = 0,
                     max_rows: int = 2000) -> KernelWidths:
    """Kernel width scales: β_x0 = 1 / mean ||x̂ - x||² of the dynamics' one-step predictions on the training
    sequences, β_z0 = 1 / median pairwise ||z - z'||² (on at most ``max_rows`` descriptors).

    METHOD.md §8: the nearest-neighbour rule is dominated by the next frame of a densely sampled sequence and
    gives kernels far too narrow for closed-loop errors; these scales are what the CV grids multiply.
    """
    err = torch.cat([(dynamics(x[1:-1], x[:-2]) - x[2:]).pow(2).sum(1) for x in x_seqs if x.shape[0] >= 3])
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(z.shape[0], generator=g)[:max_rows].to(z.device)
    d2 = torch.cdist(z[idx].double(), z[idx].double()).pow(2)
    return KernelWidths(1.0 / float(err.double().mean()), 1.0 / float(d2[d2 > 0].median()))
