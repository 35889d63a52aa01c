"""The joint regressor's problem (paper eq. 4: x = r(x̂, z)): everything a joint fit and its closed-loop scoring need,
built once and shared by the search (:mod:`~torchsil.training.joint_search`), the closed-loop refits
(:mod:`~torchsil.training.closed_loop_refits`), the shipping decision (:mod:`~torchsil.training.shipping`) and the
damping sweep.

``joint_problem``  tracker settings, the training pairs of all frames and of the selection split, the validation
                   windows' starts and the selection data → :class:`JointProblem`
``JointProblem``   ``fit`` (on all pairs, the selection split's, or with extra states), ``validate`` (validation
                   windows), ``window_errors`` / ``selection_error`` (the selection data,
                   :class:`SelectionScore`), ``make_tracker``, ``activity_floor`` (the track-loss floor)
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import torch
from torch import Tensor

from torchsil.learning.dynamics import Dynamics
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.learning.regressor_fit import KernelDesign, fit_regressor, kernel_design, make_training_pairs
from torchsil.mocap.pose import PoseCodec, angle_error
from torchsil.tracking.tracker import Tracker, TrackerConfig, on_heading_circle
from torchsil.training.config import TrainConfig, check_config
from torchsil.training.data import Features
from torchsil.training.dynamics_fit import DynamicsFit
from torchsil.training.observation_fit import ObservationFit
from torchsil.training.selection_data import (SelectionData, selection_score, selection_split, val_window_starts,
                                              window_error)

__all__ = ["JointProblem", "SelectionScore", "joint_problem"]


class SelectionScore(NamedTuple):
    """A regressor's selection error (:func:`~torchsil.training.selection_data.selection_score`) and the error of
    every selection window it comes from."""

    error: float
    window_errors: list[float]


@dataclass(frozen=True)
class JointProblem:
    """What fitting and validating a joint regressor needs (paper eq. 4: x = r(x̂, z)).

    ``params`` of :meth:`fit`: ``beta_x_scale``, ``heading_weight``, ``beta_z_scale``, ``nu``, ``C``.
    ``base_pairs``: the training pairs of all training frames; ``cv_pairs``: those of the selection split
    (``selection.fit_xs``), which the search fits on.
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
    selection: SelectionData = field(repr=False)
    cv_pairs: tuple[Tensor, Tensor, Tensor] = field(repr=False)

    def make_tracker(self, regressor: SparseKernelRegressor) -> Tracker:
        return Tracker(self.features.descriptor, self.dynamics, regressor, self.observation_regressor,
                       codec=self.codec, config=self.tracker_config)

    def with_activity_floor(self, floor: float) -> "JointProblem":
        """The same problem whose trackers use this track-loss floor."""
        return replace(self, tracker_config=replace(self.tracker_config, activity_floor=float(floor)))

    def activity_floor(self, regressor: SparseKernelRegressor) -> float:
        """The track-loss floor of a tracker with this regressor: 1e-3 × the 1 % quantile of its total kernel
        activity on its own validation track (from the true first two poses, no re-init)."""
        f = self.features
        act = self.make_tracker(regressor).track_observations(f.z_val, init=f.x_val[:2], reinit=False).total_activity
        return float(torch.quantile(act.double(), 0.01)) * 1e-3

    def beta_x(self, params: dict) -> Tensor:
        """β_x per pose dimension: β_x0 · beta_x_scale, the heading pair × heading_weight."""
        bx = torch.full((self.codec.dim,), self.beta_x0 * params["beta_x_scale"],
                        device=torch.device(self.config.device), dtype=torch.float32)
        bx[:2] *= params["heading_weight"]
        return bx

    def training_pairs(self, extra: list[Tensor] | None) -> tuple[Tensor, Tensor, Tensor]:
        """(x̂, z, x) pairs from the dynamics and jitter (plus ``extra`` x̂ sequences), x̂ on the heading circle."""
        f = self.features
        return _training_pairs(self.config, f.xs_train, f.zs_train, self.dynamics, self.tracker_config.heading_radius,
                               extra)

    def design(self, params: dict) -> KernelDesign:
        """The candidate centres and log-activations of the selection split's pairs at these kernel widths, shared
        by the ``cv`` fits that differ only in ν or C (:func:`~torchsil.learning.regressor_fit.kernel_design`)."""
        cfg = self.config
        return kernel_design(*self.cv_pairs, beta_x=self.beta_x(params),
                             beta_z=self.beta_z0 * params["beta_z_scale"], centres=cfg.max_centres, seed=cfg.seed)

    def fit(self, params: dict, extra: list[Tensor] | None = None, *, cv: bool = False,
            design: KernelDesign | None = None) -> tuple[SparseKernelRegressor, dict]:
        """Fit the joint regressor with these hyperparameters: on the base pairs, or with ``cv`` on the selection
        split's pairs (optionally through their :meth:`design` at these widths), or (``extra`` states given) on the
        base pairs plus those states' pairs."""
        cfg = self.config
        if cv and extra is not None:
            raise ValueError("'extra' states are for refits on all training frames, not for 'cv' fits")
        if design is not None and not cv:
            raise ValueError("a 'design' is built on the selection split's pairs: pass it to 'cv' fits only")
        xh, zz, xx = self.cv_pairs if cv else self.base_pairs if extra is None else self.training_pairs(extra)
        reg, info = fit_regressor(xh, zz, xx, beta_x=self.beta_x(params), beta_z=self.beta_z0 * params["beta_z_scale"],
                                  nu=params["nu"], C=params["C"], centres=cfg.max_centres, seed=cfg.seed,
                                  normalise=cfg.normalised_kernels, design=design)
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

    def window_errors(self, regressor: SparseKernelRegressor) -> list[float]:
        """Closed-loop error of every selection window (tracked from its true first two poses, no re-init)."""
        tracker = self.make_tracker(regressor)
        return [window_error(tracker.track_observations(w.z, init=w.x[:2], reinit=False).x, w)
                for w in self.selection.windows]

    def selection_error(self, regressor: SparseKernelRegressor) -> SelectionScore:
        """:func:`~torchsil.training.selection_data.selection_score` of :meth:`window_errors` (for a regressor
        fitted on the selection split)."""
        errs = self.window_errors(regressor)
        return SelectionScore(selection_score(self.selection.windows, errs), errs)


def _training_pairs(config: TrainConfig, xs: list[Tensor], zs: list[Tensor], dynamics: Dynamics,
                    heading_radius: float, extra: list[Tensor] | None) -> tuple[Tensor, Tensor, Tensor]:
    xh, zz, xx = make_training_pairs(xs, zs, dynamics, n_jitter=config.n_jitter,
                                     jitter_scale=config.jitter_scale, tangent_scale=config.tangent_scale,
                                     seed=config.seed, extra_x_hat=extra)
    return on_heading_circle(xh, heading_radius), zz, xx  # training inputs on the states' manifold


def joint_problem(config: TrainConfig, features: Features, dynamics: DynamicsFit, observation: ObservationFit,
                  codec: PoseCodec, beta_x0: float, beta_z0: float, selection: SelectionData | None = None
                  ) -> JointProblem:
    """Set up the joint fits: tracker settings, the training pairs of all frames and of the selection split (the
    same for every CV trial; only closed-loop refits add states), the validation windows' start frames and the
    selection data (default: :func:`~torchsil.training.selection_data.selection_split` of the config)."""
    check_config(config)
    selection = selection if selection is not None else selection_split(config, features)
    tracker_config = TrackerConfig(n_points=config.n_points, heading_radius=codec.heading_scale)
    radius = tracker_config.heading_radius
    base_pairs = _training_pairs(config, features.xs_train, features.zs_train, dynamics.dynamics, radius, None)
    held_out = bool(selection.fit_rows.numel()) and not bool(selection.fit_rows.all())
    cv_pairs = _training_pairs(config, selection.fit_xs, selection.fit_zs, dynamics.dynamics, radius, None) \
        if held_out else base_pairs
    val_starts = val_window_starts(len(features.x_val), config)
    return JointProblem(config=config, features=features, dynamics=dynamics.dynamics,
                        observation_regressor=observation.regressor, codec=codec, tracker_config=tracker_config,
                        beta_x0=beta_x0, beta_z0=beta_z0, val_starts=val_starts, base_pairs=base_pairs,
                        selection=selection, cv_pairs=cv_pairs)
