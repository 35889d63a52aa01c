"""The model stages of training (METHOD.md §4-8): dynamics, observation-only RVM, joint regressor, closed-loop refits.

``fit_dynamics_stage``   A, B of paper eq. 2 (λ by validation) → :class:`DynamicsFit`
``reference_widths``     the kernel width scales β_x0, β_z0 that the cross-validation grids multiply
``fit_observation_model`` the observation-only RVM x = r(z) over the grid β_z × ν (sparsest within tolerance)
                         → :class:`ObservationFit`
``joint_problem``        everything a joint-regressor fit and its closed-loop validation need, with the training
                         pairs built once → :class:`JointProblem` (``fit`` / ``validate`` / ``make_tracker``)
``search_joint``         coordinate sweeps: (β_x, β_z) jointly, then the heading weight, C, and ν (the largest ν
                         within ``sparsity_tolerance`` of the best validation error) → :class:`JointSearch`
``refit_closed_loop``    rounds on the states the tracker itself visits on the training sequences, kept only when
                         they track the validation sequence better; the track-loss floor → :class:`Refits`
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import torch
from torch import Tensor
from tqdm.auto import tqdm

from torchsil.learning.dynamics import DEFAULT_LAMBDAS, Dynamics, fit_dynamics
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.learning.regressor_fit import fit_regressor, make_training_pairs
from torchsil.mocap.pose import PoseCodec, angle_error
from torchsil.tracking.tracker import Tracker, TrackerConfig, on_heading_circle
from torchsil.training.config import TrainConfig, check_config
from torchsil.training.data import Features

__all__ = ["DynamicsFit", "ObservationFit", "JointProblem", "JointSearch", "Refits", "fit_dynamics_stage",
           "reference_widths", "fit_observation_model", "joint_problem", "search_joint", "refit_closed_loop",
           "sparsest_within", "closed_loop_x_hat"]


@dataclass(frozen=True)
class DynamicsFit:
    """The dynamics and :func:`fit_dynamics`' diagnostics (``lam``, ``spectral_radius``, ``table``, ...)."""

    dynamics: Dynamics
    info: dict


@dataclass(frozen=True)
class ObservationFit:
    """The chosen observation-only regressor, its row (with ``n_candidates``) and one row per trial."""

    regressor: SparseKernelRegressor
    info: dict
    cv_rows: list[dict]


@dataclass(frozen=True)
class JointSearch:
    """The chosen joint hyperparameters, the regressor fitted with them, its validation error and the trial rows."""

    params: dict
    regressor: SparseKernelRegressor
    info: dict
    val_error: float
    cv_rows: list[dict]


@dataclass(frozen=True)
class Refits:
    """The kept regressor after the closed-loop rounds, its validation error, one row per round (round 0: the
    search's) and the track-loss floor measured on the validation track."""

    regressor: SparseKernelRegressor
    info: dict
    val_error: float
    rows: list[dict]
    activity_floor: float


def sparsest_within(trials: list, tolerance: float):
    """Of (error, sparsity key, ...) tuples: the one with the largest key among those whose error is within
    ``tolerance`` (relative) of the best (a one-standard-error-like rule that prefers fewer relevance vectors).

    Raises:
        FloatingPointError: every error is non-finite.
    """
    finite = [t for t in trials if math.isfinite(t[0])]
    if not finite:
        raise FloatingPointError("every setting tried failed (non-finite validation error)")
    best = min(t[0] for t in finite)
    return max((t for t in finite if t[0] <= best * (1 + tolerance)), key=lambda t: t[1])


def fit_dynamics_stage(config: TrainConfig, features: Features) -> DynamicsFit:
    """Fit the dynamics on the training sequences, λ from ``config.dynamics_lams`` chosen on the validation one."""
    check_config(config)
    lam = list(config.dynamics_lams) if config.dynamics_lams is not None else DEFAULT_LAMBDAS
    dynamics, info = fit_dynamics(features.xs_train, lam=lam, validation=[features.x_val])
    return DynamicsFit(dynamics=dynamics.to(torch.device(config.device)), info=info)


def reference_widths(x_seqs: Sequence[Tensor], z: Tensor, dynamics: Dynamics, *, seed: int = 0,
                     max_rows: int = 2000) -> tuple[float, float]:
    """Kernel width scales: β_x0 = 1 / mean ||x̂ - x||² of the dynamics' one-step predictions on the training
    sequences, β_z0 = 1 / median pairwise ||z - z'||² (on at most ``max_rows`` descriptors).

    METHOD.md §8: the nearest-neighbour rule is dominated by the next frame of a densely sampled sequence and
    gives kernels far too narrow for closed-loop errors; these scales are what the CV grids multiply.
    """
    err = torch.cat([(dynamics(x[1:-1], x[:-2]) - x[2:]).pow(2).sum(1) for x in x_seqs if x.shape[0] >= 3])
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(z.shape[0], generator=g)[:max_rows].to(z.device)
    d2 = torch.cdist(z[idx].double(), z[idx].double()).pow(2)
    return 1.0 / float(err.double().mean()), 1.0 / float(d2[d2 > 0].median())


def fit_observation_model(config: TrainConfig, features: Features, beta_z0: float, *,
                          progress: bool = True) -> ObservationFit:
    """The observation-only RVM over ``obs_beta_z_scales`` × ``obs_nus``, scored on the validation sequence;
    the largest ν within ``sparsity_tolerance`` of the best wins. A failed fit scores inf."""
    check_config(config)
    dev = torch.device(config.device)
    x_train, z_train, x_val, z_val = features.x_train, features.z_train, features.x_val, features.z_val
    rows, trials = [], []
    for bz in tqdm(config.obs_beta_z_scales, desc="cv obs-only", disable=not progress):
        for nu in config.obs_nus:
            try:
                reg, info = fit_regressor(x_train.new_zeros(x_train.shape), z_train, x_train, beta_x=0.0,
                                          beta_z=beta_z0 * bz, nu=nu, C=0.0, observation_only=True,
                                          centres=config.max_centres, seed=config.seed,
                                          normalise=config.normalised_kernels)
                reg = reg.to(dev)
                err = angle_error(reg(x_val.new_zeros(x_val.shape), z_val)[0], x_val)
            except FloatingPointError:
                reg, info, err = None, {"n_candidates": config.max_centres}, math.inf
            row = {"model": "observation_only", "beta_z_scale": bz, "nu": nu,
                   "n_relevance": reg.num_relevance if reg is not None else 0, "val_error_deg": round(err, 4)}
            rows.append(row)
            trials.append((err, nu, reg, dict(row, n_candidates=info["n_candidates"])))
    _, _, regressor, info = sparsest_within(trials, config.sparsity_tolerance)
    return ObservationFit(regressor=regressor, info=info, cv_rows=rows)


def closed_loop_x_hat(tracker: Tracker, z: Tensor, x_true: Tensor) -> Tensor:
    """Track a training sequence from its true first two poses; return the dynamics predictions it made."""
    res = tracker.track_observations(z, init=x_true[:2], reinit=False)
    xs = res.x
    x_hat = x_true.clone()
    x_hat[2:] = on_heading_circle(tracker.dynamics(xs[1:-1], xs[:-2]), tracker.config.heading_radius)
    return x_hat


@dataclass(frozen=True)
class JointProblem:
    """What fitting and validating a joint regressor needs (paper eq. 4: x = r(x̂, z)).

    ``params`` of :meth:`fit`: ``beta_x_scale``, ``heading_weight``, ``beta_z_scale``, ``nu``, ``C``.
    """

    config: TrainConfig
    features: Features
    dynamics: Dynamics
    observation_regressor: SparseKernelRegressor
    codec: PoseCodec
    tracker_config: TrackerConfig
    beta_x0: float
    beta_z0: float
    val_starts: list[int]
    base_pairs: tuple[Tensor, Tensor, Tensor] = field(repr=False)

    def make_tracker(self, regressor: SparseKernelRegressor) -> Tracker:
        return Tracker(self.features.descriptor, self.dynamics, regressor, self.observation_regressor,
                       codec=self.codec, config=self.tracker_config)

    def with_activity_floor(self, floor: float) -> "JointProblem":
        """The same problem whose trackers use this track-loss floor."""
        return replace(self, tracker_config=replace(self.tracker_config, activity_floor=float(floor)))

    def beta_x(self, params: dict) -> Tensor:
        """β_x per pose dimension: β_x0 · beta_x_scale, the heading pair × heading_weight."""
        bx = torch.full((self.codec.dim,), self.beta_x0 * params["beta_x_scale"],
                        device=torch.device(self.config.device), dtype=torch.float32)
        bx[:2] *= params["heading_weight"]
        return bx

    def training_pairs(self, extra: list[Tensor] | None) -> tuple[Tensor, Tensor, Tensor]:
        """(x̂, z, x) pairs from the dynamics and jitter (plus ``extra`` x̂ sequences), x̂ on the heading circle."""
        return _training_pairs(self.config, self.features, self.dynamics, self.tracker_config.heading_radius, extra)

    def fit(self, params: dict, extra: list[Tensor] | None = None) -> tuple[SparseKernelRegressor, dict]:
        """Fit the joint regressor with these hyperparameters (on the base pairs unless ``extra`` states are given)."""
        cfg = self.config
        xh, zz, xx = self.base_pairs if extra is None else self.training_pairs(extra)
        reg, info = fit_regressor(xh, zz, xx, beta_x=self.beta_x(params), beta_z=self.beta_z0 * params["beta_z_scale"],
                                  nu=params["nu"], C=params["C"], centres=cfg.max_centres, seed=cfg.seed,
                                  normalise=cfg.normalised_kernels)
        info["n_pairs"] = int(xh.shape[0])
        return reg.to(torch.device(cfg.device)), info

    def validate(self, regressor: SparseKernelRegressor) -> float:
        """Closed-loop tracking error on the validation sequence, averaged over several windows each started
        from its true first two poses: one long track is decided by its worst moment, several are an estimate."""
        tracker = self.make_tracker(regressor)
        x_val, z_val, window = self.features.x_val, self.features.z_val, self.config.val_window
        errs = []
        for s in self.val_starts:
            e = min(s + window, len(x_val))
            res = tracker.track_observations(z_val[s:e], init=x_val[s:s + 2], reinit=False)
            errs.append(angle_error(res.x, x_val[s:e]))
        return float(sum(errs) / len(errs))


def _training_pairs(config: TrainConfig, features: Features, dynamics: Dynamics, heading_radius: float,
                    extra: list[Tensor] | None) -> tuple[Tensor, Tensor, Tensor]:
    xh, zz, xx = make_training_pairs(features.xs_train, features.zs_train, dynamics, n_jitter=config.n_jitter,
                                     jitter_scale=config.jitter_scale, tangent_scale=config.tangent_scale,
                                     seed=config.seed, extra_x_hat=extra)
    return on_heading_circle(xh, heading_radius), zz, xx  # training inputs on the states' manifold


def joint_problem(config: TrainConfig, features: Features, dynamics: DynamicsFit, observation: ObservationFit,
                  codec: PoseCodec, beta_x0: float, beta_z0: float) -> JointProblem:
    """Set up the joint fits: tracker settings, the training pairs (the same for every CV trial; only
    closed-loop refits add states) and the validation windows' start frames."""
    check_config(config)
    tracker_config = TrackerConfig(n_points=config.n_points, heading_radius=codec.heading_scale)
    base_pairs = _training_pairs(config, features, dynamics.dynamics, tracker_config.heading_radius, None)
    n_val = len(features.x_val)
    val_starts = [int(s) for s in torch.linspace(0, n_val - config.val_window, config.val_starts).round().tolist()] \
        if n_val > config.val_window else [0]
    return JointProblem(config=config, features=features, dynamics=dynamics.dynamics,
                        observation_regressor=observation.regressor, codec=codec, tracker_config=tracker_config,
                        beta_x0=beta_x0, beta_z0=beta_z0, val_starts=val_starts, base_pairs=base_pairs)


def _trial_row(trial: dict, reg, err: float) -> dict:
    return {"model": "joint", **{k: str(x) if k == "C" else x for k, x in trial.items()},
            "n_relevance": reg.num_relevance if reg is not None else 0, "val_error_deg": round(err, 4)}


def search_joint(problem: JointProblem, *, progress: bool = True) -> JointSearch:
    """Coordinate sweeps over the joint hyperparameters, each scored by :meth:`JointProblem.validate`.

    Start: β_x scale 1, the first heading weight, the middle β_z scale and ν, the first C. Sweeps, each around
    the best so far: the kernel widths (β_x, β_z) jointly (they trade off, paper §4.2), the heading weight, C, and
    last ν, where the largest ν within ``sparsity_tolerance`` of the best error wins. A setting already tried is
    not fitted again; a failed fit scores inf.

    Raises:
        FloatingPointError: the chosen setting's fit failed (every setting failed).
    """
    cfg = problem.config
    params = {"beta_x_scale": 1.0, "heading_weight": cfg.heading_weights[0],
              "beta_z_scale": cfg.beta_z_scales[len(cfg.beta_z_scales) // 2], "nu": cfg.nus[len(cfg.nus) // 2],
              "C": cfg.dampings[0]}
    sweeps = [(("beta_x_scale", "beta_z_scale"), [(a, b) for a in cfg.beta_x_scales for b in cfg.beta_z_scales]),
              (("heading_weight",), [(v,) for v in cfg.heading_weights]), (("C",), [(v,) for v in cfg.dampings]),
              (("nu",), [(v,) for v in cfg.nus])]
    seen: dict = {}
    rows: list[dict] = []
    bar = tqdm(total=sum(len(v) for _, v in sweeps), desc="cv joint", disable=not progress)
    for keys, values in sweeps:
        trials = []
        for v in values:
            trial = dict(params, **dict(zip(keys, v)))
            sig = json.dumps(trial, sort_keys=True, default=str)
            if sig not in seen:
                try:
                    reg, info = problem.fit(trial, None)
                    err = problem.validate(reg)
                except FloatingPointError:
                    reg, info, err = None, {}, math.inf
                seen[sig] = (err, reg, info)
                rows.append(_trial_row(trial, reg, err))
            trials.append((seen[sig][0], trial["nu"], trial, None))
            bar.update(1)
        if keys == ("nu",):  # sparsity: the largest ν within tolerance of the best validation error
            params = dict(sparsest_within(trials, cfg.sparsity_tolerance)[2])
        else:
            params = dict(min(trials, key=lambda t: t[0])[2])
    bar.close()
    chosen = dict(params)
    best_err, regressor, info = seen[json.dumps(chosen, sort_keys=True, default=str)]
    if regressor is None:
        raise FloatingPointError("every joint-regressor setting failed; widen the kernel grids")
    return JointSearch(params=chosen, regressor=regressor, info=info, val_error=best_err, cv_rows=rows)


def refit_closed_loop(problem: JointProblem, search: JointSearch) -> Refits:
    """``config.closed_loop_rounds`` refits, each on the states the previous round's tracker visits on the
    training sequences (METHOD.md §8, closed-loop drift); a refit is kept only when it tracks the validation
    sequence better. Then the track-loss floor: 1e-3 × the 1 % quantile of the kept tracker's total kernel
    activity on its own validation track."""
    cfg, f = problem.config, problem.features
    regressor, info, best_err = search.regressor, search.info, search.val_error
    rows = [{"round": 0, "val_error_deg": round(best_err, 4), "n_relevance": regressor.num_relevance}]
    current = regressor
    for r in range(cfg.closed_loop_rounds):
        extra = [closed_loop_x_hat(problem.make_tracker(current), z, x) for z, x in zip(f.zs_train, f.xs_train)]
        cand, cand_info = problem.fit(search.params, extra)
        current = cand
        err = problem.validate(cand)
        rows.append({"round": r + 1, "val_error_deg": round(err, 4), "n_relevance": cand.num_relevance})
        if err < best_err:
            regressor, info, best_err = cand, cand_info, err
    act = problem.make_tracker(regressor).track_observations(f.z_val, init=f.x_val[:2], reinit=False).total_activity
    floor = float(torch.quantile(act.double(), 0.01)) * 1e-3
    return Refits(regressor=regressor, info=info, val_error=best_err, rows=rows, activity_floor=floor)
