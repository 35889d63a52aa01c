"""The observation-only RVM x = r(z) of training (METHOD.md §5, paper §4): the paper's pure observation regressor,
the joint model's rival and its fallback.

``fit_observation_model``  the grid of forms (with / without the linear term L z) × β_z × ν, scored on the
                           validation sequence, the sparsest within tolerance chosen → :class:`ObservationFit`
``fit_observation_split``  the chosen β_z, ν refitted on the selection split's rows (what the shipping decision,
                           :mod:`~torchsil.training.shipping`, scores against the joint model)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from tqdm.auto import tqdm

from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.learning.regressor_fit import KernelDesign, fit_regressor, kernel_design
from torchsil.mocap.pose import angle_error
from torchsil.training.config import TrainConfig, check_config
from torchsil.training.data import Features
from torchsil.training.sparsity import Trial, sparsest_over_forms

if TYPE_CHECKING:
    from torchsil.training.joint_problem import JointProblem

__all__ = ["ObservationFit", "fit_observation_model", "fit_observation_split"]


@dataclass(frozen=True)
class ObservationFit:
    """The chosen observation-only regressor, its row (with ``n_candidates``) and one row per trial."""

    regressor: SparseKernelRegressor
    info: dict
    cv_rows: list[dict]


def fit_observation_model(config: TrainConfig, features: Features, beta_z0: float, *,
                          progress: bool = True) -> ObservationFit:
    """The observation-only RVM over its forms (``obs_linear_z``: without and / or with the linear term L z) ×
    ``obs_beta_z_scales`` × ``obs_nus``, scored on the validation sequence. A failed fit scores inf.

    The rule (:func:`~torchsil.training.sparsity.sparsest_within` twice): within each form, the largest ν within
    ``sparsity_tolerance`` of that form's best validation error; then, of the forms' picks, the one with the fewest
    relevance vectors within ``sparsity_tolerance`` of the better pick. So the linear term is taken only where it
    validates about as well as the kernels alone: on the default data it does (231 kept at 6.97° against 343 at
    6.95°), on a small training set validated on another motion it can extrapolate worse and is then left out."""
    check_config(config)
    x_train, z_train = features.x_train, features.z_train
    forms = {"choose": (False, True), "yes": (True,), "no": (False,)}[config.obs_linear_z]
    rows, trials = [], {lin: [] for lin in forms}
    no_x_hat = x_train.new_zeros(x_train.shape)
    bar = tqdm(total=len(config.obs_beta_z_scales) * len(forms) * len(config.obs_nus), desc="cv obs-only",
               disable=not progress)
    for bz in config.obs_beta_z_scales:
        design = kernel_design(no_x_hat, z_train, x_train, beta_x=0.0, beta_z=beta_z0 * bz, observation_only=True,
                               centres=config.max_centres, seed=config.seed)  # shared by the ν grid and the forms
        for lin in forms:
            for nu in config.obs_nus:
                trial = _observation_trial(config, features, design, beta_z0 * bz, nu, lin)
                row = {"model": "observation_only", "linear_z": lin, "beta_z_scale": bz, "nu": nu,
                       "n_relevance": trial.value.num_relevance if trial.value is not None else 0,
                       "val_error_deg": round(trial.error, 4)}
                rows.append(row)
                trials[lin].append(trial._replace(info=dict(row, n_candidates=trial.info["n_candidates"])))
                bar.update()
                bar.set_postfix(linear_z=lin, nu=f"{nu:g}", kept=row["n_relevance"], val=f"{trial.error:.2f}")
    bar.close()
    chosen = sparsest_over_forms(trials, config.sparsity_tolerance)
    return ObservationFit(regressor=chosen.value, info=chosen.info, cv_rows=rows)


def _observation_trial(config: TrainConfig, features: Features, design: KernelDesign, beta_z: float, nu: float,
                       linear_z: bool) -> Trial:
    """One observation-only fit of the grid through its kernel ``design``, scored on the validation sequence:
    (error, ν, regressor, the fit's info); a failed fit is (inf, ν, None, {"n_candidates": max_centres})."""
    x_train, z_train, x_val, z_val = features.x_train, features.z_train, features.x_val, features.z_val
    no_x_hat = design.pairs[0]  # the design's x̂: zeros
    try:
        reg, info = fit_regressor(no_x_hat, z_train, x_train, beta_x=0.0, beta_z=beta_z, nu=nu, C=0.0,
                                  observation_only=True, centres=config.max_centres, seed=config.seed,
                                  normalise=config.normalised_kernels, linear_z=linear_z, design=design)
        reg = reg.to(torch.device(config.device))
        err = angle_error(reg(x_val.new_zeros(x_val.shape), z_val)[0], x_val)
    except FloatingPointError:
        return Trial(math.inf, nu, None, {"n_candidates": config.max_centres})
    return Trial(err, nu, reg, info)


def fit_observation_split(problem: "JointProblem", observation: ObservationFit) -> SparseKernelRegressor:
    """The observation-only regressor with its chosen β_z, ν refitted on the selection split's rows (the very
    regressor of ``observation`` when nothing is held out)."""
    cfg, f, rows = problem.config, problem.features, problem.selection.fit_rows
    if bool(rows.all()):
        return observation.regressor
    x, z = f.x_train[rows.to(f.x_train.device)], f.z_train[rows.to(f.z_train.device)]
    beta_z = problem.beta_z0 * observation.info["beta_z_scale"]
    reg, _ = fit_regressor(x.new_zeros(x.shape), z, x, beta_x=0.0, beta_z=beta_z, nu=observation.info["nu"],
                           C=0.0, observation_only=True, centres=cfg.max_centres, seed=cfg.seed,
                           normalise=cfg.normalised_kernels, linear_z=bool(observation.info.get("linear_z", False)))
    return reg.to(torch.device(cfg.device))
