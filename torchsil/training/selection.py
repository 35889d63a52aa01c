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
                         they track the validation sequence better (run only for a shipped joint model:
                         ``refit_skip_reason``); the track-loss floor → :class:`Refits`
``select_model``         the shipped model: the joint regressor, or the observation-only one when the joint loses
                         to it or to the best peer on the selection data; and the tracker's default mode (offline
                         multiple hypotheses unless the single-hypothesis tracker beats it there) → :class:`Selection`
``hypothesis_stage``     the offline / online modes' examples and noise scales (on the selection split's rows for
                         the selection, on all rows for the shipped tracker)

Selection data (:func:`selection_split`). Hyperparameters used to be chosen on the closed-loop error over the
validation sequence alone, and a validation walk that does not turn did not warn of a joint model that fails on
turns (issue 10). The selection data is now the validation windows AND held-out frames of the training motions:
the last ``holdout_fraction`` (default 20 %) of every training motion, in all its rendered views (the views of a
motion are one group: what is held out of one view is held out of all), is left out of the regressor fits of the
search and tracked closed-loop, from its true first two poses, at ``holdout_views`` camera azimuths (windows of at
most ``val_window`` frames). A looping clip repeated with ``:xN`` holds out the last ``holdout_fraction`` of every
cycle instead (:func:`held_out_frames`): its last 20 % of frames would repeat poses of its earlier cycles, and a
kNN peer would then match them exactly. A trial's *selection error* is the mean of the validation windows' mean
eq.-5 error and the held-out windows' mean (the user's validation sequence weighs as much as all the hold-outs).
The chosen setting is then refitted on everything. Why held-out stretches and not leave-one-motion-out: one fit
per trial instead of one per motion (5x the search's cost on the default data, past the 10-minute budget), and a
held-out stretch is motion the fit has not seen, tracked exactly as at run time. Its limits: the dynamics (a
linear model, λ by validation) are fitted on all training frames; the held-out stretches of a short loop are
short (on the default DeepMimic clips, 5-8 frames per cycle: a one-step test more than a drift test, which the
validation windows still are); a motion unlike every other training motion (the only run) is not tested as a
whole motion.

Shipping rule (:func:`decide_shipped`): the observation-only model (its β_z, ν as chosen on the validation
sequence), the chosen joint setting (the search's own fit, before the closed-loop rounds) and the peers are all
fitted on the same selection split (training less the held-out frames) and scored on the same windows (the
peers per frame, the first two frames of each window given, as the trackers get them). The joint model is shipped
only when its selection error is below the observation-only model's and no worse than the best peer's; otherwise
the observation-only regressor is shipped as the tracker's regressor (a ``SparseKernelRegressor`` with β_x = 0,
C = 0, so ``Tracker(regressor=observation_regressor)`` tracks exactly as observation-only). When the best peer
beats both, the verdict says so (a peer is no tracker: it has no dynamics and no track-loss signal).

Default mode (:func:`decide_default_mode`): the offline mode (second-order Viterbi over training examples,
:func:`torchsil.runtime.sequence.track_offline`) is scored on the same windows from an automatic start, its
examples those of the selection split only (:func:`hypothesis_stage` with ``rows``: no held-out frame is an
example, so it cannot look its answer up). It is the tracker's ``TrackerConfig.default_mode`` (what
``mode="auto"`` runs) unless the shipped regressor's single-hypothesis error there is lower; a peer that beats the
chosen mode is a WARNING in the verdict.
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
from torchsil.learning.hypothesis_model import fit_hypothesis_model
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.learning.regressor_fit import KernelDesign, fit_regressor, kernel_design, make_training_pairs
from torchsil._checks import check_param
from torchsil.mocap.pose import PoseCodec, angle_error
from torchsil.mocap.sources import parse_spec
from torchsil.tracking.tracker import Tracker, TrackerConfig, on_heading_circle
from torchsil.training.config import TrainConfig, check_config
from torchsil.training.data import Features

__all__ = ["DynamicsFit", "ObservationFit", "JointProblem", "JointSearch", "Refits", "SelectionWindow",
           "SelectionData", "Selection", "fit_dynamics_stage", "reference_widths", "fit_observation_model",
           "selection_split", "held_out_frames", "val_window_starts", "joint_problem", "search_joint",
           "refit_closed_loop", "refit_skip_reason", "select_model", "decide_shipped", "decide_default_mode",
           "mode_window_errors", "hypothesis_stage", "training_runs", "choose_copy_penalty",
           "fit_observation_split", "as_joint_form",
           "shipped_tracker",
           "sparsest_within", "sparsest_over_forms", "closed_loop_x_hat", "window_error", "selection_score"]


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
    """The chosen joint hyperparameters; the regressor fitted with them on everything (``regressor``, ``info``)
    and its validation-window error (``val_error``); the same setting fitted on the selection split
    (``cv_regressor``) and its selection error and per-window errors; one row per trial."""

    params: dict
    regressor: SparseKernelRegressor
    info: dict
    val_error: float
    cv_rows: list[dict]
    cv_regressor: SparseKernelRegressor
    selection_error: float
    window_errors: list[float]


@dataclass(frozen=True)
class SelectionWindow:
    """One stretch of the selection data, tracked from its true first two poses.

    ``group``: ``"val"`` (the validation sequence) or ``"holdout"`` (a held-out stretch of a training motion).

    Shape:
        z [T, d], x [T, m], T >= 3.
    """

    name: str
    group: str
    z: Tensor = field(repr=False)
    x: Tensor = field(repr=False)


@dataclass(frozen=True)
class SelectionData:
    """The selection data (module docstring): the windows, and the training data less the held-out frames.

    ``fit_xs`` / ``fit_zs``: the training sequences in pieces outside their held-out frames; ``fit_rows``:
    Tensor[N] bool over the training rows (``Features.x_train``), True where a row is in the selection split.
    """

    method: str
    windows: list[SelectionWindow]
    fit_xs: list[Tensor] = field(repr=False)
    fit_zs: list[Tensor] = field(repr=False)
    fit_rows: Tensor = field(repr=False)

    def describe(self) -> list[dict]:
        """One row per window: name, group, frames."""
        return [{"name": w.name, "group": w.group, "frames": int(w.x.shape[0])} for w in self.windows]


@dataclass(frozen=True)
class Selection:
    """Which model is shipped and why: the selection error of every competitor (``errors``: ``joint``,
    ``observation_only``, ``offline`` when scored, and each peer), their per-window errors, the shipped regressor's
    name and the verdict; the tracker's ``default_mode`` (what ``mode="auto"`` runs) and why."""

    method: str
    windows: list[dict]
    errors: dict[str, float]
    window_errors: dict[str, list[float]]
    shipped: str
    verdict: str
    default_mode: str = "single"
    mode_verdict: str = ""
    copy_penalty: dict = field(default_factory=dict)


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
    """The observation-only RVM over its forms (``obs_linear_z``: without and / or with the linear term L z) ×
    ``obs_beta_z_scales`` × ``obs_nus``, scored on the validation sequence. A failed fit scores inf.

    The rule (:func:`sparsest_within` twice): within each form, the largest ν within ``sparsity_tolerance`` of that
    form's best validation error; then, of the forms' picks, the one with the fewest relevance vectors within
    ``sparsity_tolerance`` of the better pick. So the linear term is taken only where it validates about as well as
    the kernels alone: on the default data it does (231 kept at 6.97° against 343 at 6.95°), on a small training
    set validated on another motion it can extrapolate worse and is then left out."""
    check_config(config)
    dev = torch.device(config.device)
    x_train, z_train, x_val, z_val = features.x_train, features.z_train, features.x_val, features.z_val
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
                try:
                    reg, info = fit_regressor(no_x_hat, z_train, x_train, beta_x=0.0,
                                              beta_z=beta_z0 * bz, nu=nu, C=0.0, observation_only=True,
                                              centres=config.max_centres, seed=config.seed,
                                              normalise=config.normalised_kernels, linear_z=lin, design=design)
                    reg = reg.to(dev)
                    err = angle_error(reg(x_val.new_zeros(x_val.shape), z_val)[0], x_val)
                except FloatingPointError:
                    reg, info, err = None, {"n_candidates": config.max_centres}, math.inf
                row = {"model": "observation_only", "linear_z": lin, "beta_z_scale": bz, "nu": nu,
                       "n_relevance": reg.num_relevance if reg is not None else 0, "val_error_deg": round(err, 4)}
                rows.append(row)
                trials[lin].append((err, nu, reg, dict(row, n_candidates=info["n_candidates"])))
                bar.update()
                bar.set_postfix(linear_z=lin, nu=f"{nu:g}", kept=row["n_relevance"], val=f"{err:.2f}")
    bar.close()
    _, _, regressor, info = sparsest_over_forms(trials, config.sparsity_tolerance)
    return ObservationFit(regressor=regressor, info=info, cv_rows=rows)


def sparsest_over_forms(trials: dict, tolerance: float):
    """:func:`sparsest_within` per model form, then across the forms' picks by relevance count.

    Args:
        trials: form → (error, ν, regressor, info) tuples, info with ``n_relevance``.
        tolerance: relative, as in :func:`sparsest_within`.

    Returns:
        the chosen tuple: within each form the largest ν within ``tolerance`` of that form's best error; of those
        picks (ν is not comparable across forms) the one with the fewest relevance vectors within ``tolerance``
        of the best pick's error.

    Raises:
        FloatingPointError: every error of every form is non-finite.

    Example:
        >>> t = {False: [(6.6, 3e2, None, {"n_relevance": 1000}), (6.9, 2e4, None, {"n_relevance": 343})],
        ...      True: [(6.6, 3e2, None, {"n_relevance": 1000}), (6.9, 2.5e4, None, {"n_relevance": 231})]}
        >>> sparsest_over_forms(t, 0.05)[3]["n_relevance"]
        231
    """
    picks = [sparsest_within(t, tolerance) for t in trials.values() if any(math.isfinite(e[0]) for e in t)]
    if not picks:
        raise FloatingPointError("every setting tried failed (non-finite validation error)")
    chosen = sparsest_within([(t[0], -t[3]["n_relevance"], t) for t in picks], tolerance)
    return chosen[2]


def closed_loop_x_hat(tracker: Tracker, z: Tensor, x_true: Tensor) -> Tensor:
    """Track a training sequence from its true first two poses; return the dynamics predictions it made."""
    res = tracker.track_observations(z, init=x_true[:2], reinit=False)
    xs = res.x
    x_hat = x_true.clone()
    x_hat[2:] = on_heading_circle(tracker.dynamics(xs[1:-1], xs[:-2]), tracker.config.heading_radius)
    return x_hat


def window_error(x_est: Tensor, window: SelectionWindow) -> float:
    """The eq.-5 error of an estimate of a window; its first two frames are the true poses (as a tracker gets them)."""
    x_est = x_est.clone()
    x_est[:2] = window.x[:2].to(x_est)
    return angle_error(x_est, window.x.to(x_est))


def selection_score(windows: Sequence[SelectionWindow], errors: Sequence[float]) -> float:
    """The selection error: the mean of the validation windows' mean error and the held-out windows' mean error
    (either part alone when the other is empty)."""
    parts = []
    for group in ("val", "holdout"):
        e = [err for w, err in zip(windows, errors) if w.group == group]
        if e:
            parts.append(sum(e) / len(e))
    return float(sum(parts) / len(parts))


def _chunks(start: int, stop: int, width: int) -> list[tuple[int, int]]:
    """[start, stop) cut into pieces of at most ``width`` frames; a last piece under 3 frames joins the one before."""
    cuts = [(s, min(s + width, stop)) for s in range(start, stop, width)]
    if len(cuts) > 1 and cuts[-1][1] - cuts[-1][0] < 3:
        cuts[-2:] = [(cuts[-2][0], cuts[-1][1])]
    return cuts


def val_window_starts(n_val: int, config: TrainConfig) -> list[int]:
    """Start frames of the ``config.val_starts`` validation windows of ``config.val_window`` frames, evenly spread."""
    w = config.val_window
    return [int(s) for s in torch.linspace(0, n_val - w, config.val_starts).round().tolist()] if n_val > w else [0]


def _runs(mask: list[bool]) -> list[tuple[int, int]]:
    """The maximal runs [a, e) of True in ``mask``."""
    runs, a = [], None
    for t, m in enumerate(mask + [False]):
        if m and a is None:
            a = t
        elif not m and a is not None:
            runs.append((a, t))
            a = None
    return runs


def held_out_frames(n_frames: int, repeats: int, fraction: float) -> list[bool]:
    """Which frames of a training motion are held out: those whose phase in the motion's loop is in the last
    ``fraction`` of it (phase = (t mod P) / P, P = n_frames / repeats).

    ``repeats = 1`` (a motion file): the last ``fraction`` of the motion, one contiguous block. A looping clip
    repeated ``:xN`` holds out the same stretch of the loop in every repeat (the last ``fraction`` of each
    cycle), so that no repeat of a held-out pose stays in the fit.

    Example:
        >>> held_out_frames(10, 1, 0.2)
        [False, False, False, False, False, False, False, False, True, True]
        >>> held_out_frames(10, 2, 0.2)
        [False, False, False, False, True, False, False, False, False, True]
    """
    check_param("n_frames", n_frames, kind=int, low=0)
    check_param("repeats", repeats, kind=int, low=1)
    check_param("fraction", fraction, low=0.0, high=1.0)
    period = n_frames / repeats
    return [fraction > 0 and (t % period) / period >= 1.0 - fraction - 1e-9 for t in range(n_frames)]


def selection_split(config: TrainConfig, features: Features) -> SelectionData:
    """The selection data (module docstring): ``config.val_starts`` validation windows of ``config.val_window``
    frames, plus the held-out frames of every training motion (:func:`held_out_frames`: the last
    ``config.holdout_fraction`` of it, or of every cycle of a ``:xN`` loop) left out of the fits in all views and
    tracked at ``config.holdout_views`` of the ``config.views`` azimuths (each contiguous held-out stretch its
    own window, cut at ``val_window`` frames).

    The training sequences are motion-major (every view of motion 0, then of motion 1, ...), in the order of
    ``config.train``, as :func:`~torchsil.training.data.render_sets` makes them, repeated once per appearance
    group (the plain renders, then each ``config.appearance_copies`` copy: issue 15); every group holds the same
    frames out of the fits, and the held-out windows are tracked in the first group only (the plain renders,
    unless ``keep_plain=False``), like the validation and test renders. The joint fits take the
    training sequences cut into the contiguous pieces outside the held-out frames (pieces under 3 frames give
    no dynamics pairs and are left out of ``fit_xs``, still counted in ``fit_rows``); a held-out stretch under 3
    frames is held out but not tracked (no frame after the two given ones).

    Raises:
        ValueError: the training sequences are not ``views`` per motion of ``config.train`` (times the
            appearance groups).
    """
    check_config(config)
    f, V = features, config.views
    specs = [parse_spec(s) for s in config.train]
    groups = config.appearance_copies + (1 if config.keep_plain else 0)
    if len(f.xs_train) != groups * len(specs) * V:
        raise ValueError(f"'features' has {len(f.xs_train)} training sequences, not {V} views for each of the "
                         f"{len(specs)} motions of config.train in each of {groups} appearance group(s)")
    n_val, w = len(f.x_val), config.val_window
    windows = [SelectionWindow(f"val[{s}:{min(s + w, n_val)}]", "val", f.z_val[s:s + w], f.x_val[s:s + w])
               for s in val_window_starts(n_val, config)]
    views = sorted({int(round(v)) for v in torch.linspace(0, V, config.holdout_views + 1)[:-1].tolist()})
    fit_xs, fit_zs, rows = [], [], []
    for g, (i, (src, repeats)) in ((g, m) for g in range(groups) for m in enumerate(specs)):
        first = (g * len(specs) + i) * V  # this motion's first sequence in appearance group g
        T = len(f.xs_train[first])
        held = held_out_frames(T, repeats, config.holdout_fraction)
        kept = [(a, e) for a, e in _runs([not h for h in held]) if e - a >= 3]
        for v in range(V):
            x, z = f.xs_train[first + v], f.zs_train[first + v]
            fit_xs += [x[a:e] for a, e in kept]
            fit_zs += [z[a:e] for a, e in kept]
            rows.append(~torch.tensor(held, dtype=torch.bool, device=x.device))
            if g == 0 and v in views:
                az = round(360.0 * v / V + config.val_azimuth_deg, 1)
                windows += [SelectionWindow(f"{src}@{az:g}deg[{c}:{d}]", "holdout", z[c:d], x[c:d])
                            for a, e in _runs(held) if e - a >= 3 for c, d in _chunks(a, e, w)]
    fit_rows = torch.cat(rows)
    if bool(fit_rows.any()) and not fit_xs:
        raise ValueError("holding out config.holdout_fraction of every motion leaves no training piece of 3 frames")
    has_holdout = any(wd.group == "holdout" for wd in windows)
    method = ("validation windows + held-out training frames: the last {:.0%} of every training motion (of every "
              "cycle of a ':xN' loop), in all its views, out of the fits, tracked closed-loop at {} azimuth(s); "
              "selection error = mean(val-window mean, held-out-window mean)"
              .format(config.holdout_fraction, len(views)) if has_holdout else "validation windows only")
    return SelectionData(method=method, windows=windows, fit_xs=fit_xs, fit_zs=fit_zs, fit_rows=fit_rows)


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

    def selection_error(self, regressor: SparseKernelRegressor) -> tuple[float, list[float]]:
        """:func:`selection_score` of :meth:`window_errors` (for a regressor fitted on the selection split)."""
        errs = self.window_errors(regressor)
        return selection_score(self.selection.windows, errs), errs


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
    selection data (default: :func:`selection_split` of the config)."""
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


def _trial_row(trial: dict, reg, err: float, windows: Sequence[SelectionWindow], errs: Sequence[float]) -> dict:
    def part(group):
        e = [x for w, x in zip(windows, errs) if w.group == group]
        return round(sum(e) / len(e), 4) if e else None
    return {"model": "joint", **{k: str(x) if k == "C" else x for k, x in trial.items()},
            "n_relevance": reg.num_relevance if reg is not None else 0, "selection_error_deg": round(err, 4),
            "val_windows_error_deg": part("val"), "holdout_error_deg": part("holdout")}


def _widths_key(params: dict) -> tuple:
    """The hyperparameters a :class:`KernelDesign` depends on (the kernel widths)."""
    return params["beta_x_scale"], params["heading_weight"], params["beta_z_scale"]


def search_joint(problem: JointProblem, *, progress: bool = True) -> JointSearch:
    """Coordinate sweeps over the joint hyperparameters, each fitted on the selection split and scored by its
    selection error (:meth:`JointProblem.selection_error`: the validation windows and the held-out stretches); the
    chosen setting is then refitted on all training frames.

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
    designs: dict = {}  # kernel widths -> KernelDesign: the C and ν sweeps refit at the centre's widths
    rows: list[dict] = []
    bar = tqdm(total=sum(len(v) for _, v in sweeps), desc="cv joint", disable=not progress)
    for keys, values in sweeps:
        trials = []
        for v in values:
            trial = dict(params, **dict(zip(keys, v)))
            sig = json.dumps(trial, sort_keys=True, default=str)
            if sig not in seen:
                widths = _widths_key(trial)
                designs = {k: d for k, d in designs.items() if k in (widths, _widths_key(params))}  # bound memory
                try:
                    if widths not in designs:
                        designs[widths] = problem.design(trial)
                    reg, info = problem.fit(trial, None, cv=True, design=designs[widths])
                    err, errs = problem.selection_error(reg)
                except FloatingPointError:
                    reg, info, err, errs = None, {}, math.inf, [math.inf] * len(problem.selection.windows)
                seen[sig] = (err, reg, info, errs)
                rows.append(_trial_row(trial, reg, err, problem.selection.windows, errs))
            trials.append((seen[sig][0], trial["nu"], trial, None))
            bar.update(1)
        if keys == ("nu",):  # sparsity: the largest ν within tolerance of the best validation error
            params = dict(sparsest_within(trials, cfg.sparsity_tolerance)[2])
        else:
            params = dict(min(trials, key=lambda t: t[0])[2])
    bar.close()
    chosen = dict(params)
    best_err, cv_regressor, cv_info, errs = seen[json.dumps(chosen, sort_keys=True, default=str)]
    if cv_regressor is None:
        raise FloatingPointError("every joint-regressor setting failed; widen the kernel grids")
    if problem.cv_pairs is problem.base_pairs:  # nothing held out: the search's fit is the full fit
        regressor, info = cv_regressor, cv_info
    else:
        regressor, info = problem.fit(chosen, None)
    return JointSearch(params=chosen, regressor=regressor, info=info, val_error=problem.validate(regressor),
                       cv_rows=rows, cv_regressor=cv_regressor, selection_error=best_err, window_errors=errs)


def refit_skip_reason(selection: "Selection") -> str | None:
    """Why the closed-loop rounds are not run for this selection (``None``: they are, the joint model is shipped)."""
    return None if selection.shipped == "joint" else f"the selection ships {selection.shipped}, not the joint model"


def refit_closed_loop(problem: JointProblem, search: JointSearch, *, skip: str | None = None) -> Refits:
    """Up to ``config.closed_loop_rounds`` refits, each on the states the previous round's (kept) tracker visits
    on the training sequences (METHOD.md §8, closed-loop drift); a refit is kept only when it tracks the
    validation sequence better, and the rounds stop at the first refit that is not (a later round would start
    from the states of a tracker the selection rejected; rows say ``kept``). Then the track-loss floor: 1e-3 ×
    the 1 % quantile of the kept tracker's total kernel activity on its own validation track.

    ``skip``: run no round and say why in the rows (``{"round": 1, "skipped": skip}``). The pipeline skips them
    when the selection does not ship the joint model (:func:`decide_shipped` scores the search's own fit, not
    the refits, so the rounds cannot change what is shipped; they only refine the report's joint row): on the
    default data that is a tracking pass of every training sequence and a fit, about 25 s, thrown away."""
    cfg, f = problem.config, problem.features
    regressor, info, best_err = search.regressor, search.info, search.val_error
    rows = [{"round": 0, "val_error_deg": round(best_err, 4), "n_relevance": regressor.num_relevance, "kept": True}]
    if skip is not None:
        check_param("skip", skip, kind=str)
        rows.append({"round": 1, "skipped": skip})
    for r in range(cfg.closed_loop_rounds if skip is None else 0):
        extra = [closed_loop_x_hat(problem.make_tracker(regressor), z, x) for z, x in zip(f.zs_train, f.xs_train)]
        cand, cand_info = problem.fit(search.params, extra)
        err = problem.validate(cand)
        better = err < best_err
        rows.append({"round": r + 1, "val_error_deg": round(err, 4), "n_relevance": cand.num_relevance,
                     "kept": better})
        if not better:
            break
        regressor, info, best_err = cand, cand_info, err
    act = problem.make_tracker(regressor).track_observations(f.z_val, init=f.x_val[:2], reinit=False).total_activity
    floor = float(torch.quantile(act.double(), 0.01)) * 1e-3
    return Refits(regressor=regressor, info=info, val_error=best_err, rows=rows, activity_floor=floor)


def fit_observation_split(problem: JointProblem, observation: ObservationFit) -> SparseKernelRegressor:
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


def decide_shipped(errors: dict[str, float]) -> tuple[str, str]:
    """The shipping rule on selection errors (module docstring).

    Args:
        errors: ``joint``, ``observation_only`` and any peers (other keys) → selection error (degrees).

    Returns:
        (``"joint"`` or ``"observation_only"``, the verdict: one line naming every competitor's error).

    Example:
        >>> decide_shipped({"joint": 5.0, "observation_only": 6.0, "knn": 7.0})[0]
        'joint'
        >>> decide_shipped({"joint": 5.0, "observation_only": 6.0, "knn": 4.0})[0]
        'observation_only'
    """
    for k in ("joint", "observation_only"):
        if k not in errors:
            raise ValueError(f"'errors' must hold a '{k}' selection error, got keys {sorted(errors)}")
    peers = {k: v for k, v in errors.items() if k not in ("joint", "observation_only")}
    j, o = errors["joint"], errors["observation_only"]
    best_peer = min(peers, key=lambda k: peers[k]) if peers else None
    p = peers[best_peer] if best_peer else math.inf
    ship_joint = math.isfinite(j) and j < o and j <= p
    shipped = "joint" if ship_joint else "observation_only"
    table = ", ".join(f"{k} {v:.2f}" for k, v in sorted(errors.items(), key=lambda kv: kv[1]))
    if ship_joint:
        why = "the joint model beats the observation-only model and every peer"
    elif j >= o:
        why = "the joint model loses to the observation-only model: FALLBACK to observation-only"
    else:
        why = f"the joint model loses to the peer {best_peer}: FALLBACK to observation-only"
    verdict = f"shipped {shipped} ({why}); selection errors (deg): {table}"
    if best_peer is not None and p < min(j, o):
        verdict += (f". WARNING: the peer {best_peer} ({p:.2f} deg) beats both trackers on the selection data "
                    f"(joint {j:.2f}, observation-only {o:.2f})")
    return shipped, verdict


def hypothesis_stage(config: TrainConfig, features: Features, empty: Tensor, codec: PoseCodec, dynamics: DynamicsFit,
                     rows: Tensor | None = None, mirrors=None):
    """The hypothesis model (:func:`~torchsil.learning.hypothesis_model.fit_hypothesis_model`) on the training
    examples that have a silhouette (``~empty``, Tensor[N] bool over the training rows), restricted to ``rows``
    (the selection split's ``fit_rows``: no held-out frame may be an example) when given; with ``mirrors``
    (:class:`~torchsil.training.data.MirrorFeatures`, row for row) their rendered mirrors too (rows whose mirror has
    a silhouette); noise scales measured on the validation sequence. Returns (model, diagnostics)."""
    keep = ~empty.to(features.z_train.device)
    if rows is not None:
        keep = keep & rows.to(keep.device)
    mirrored = None
    if mirrors is not None:
        keep = keep & ~mirrors.empty.to(keep.device)
        mirrored = (mirrors.z[keep], mirrors.x[keep])
    return fit_hypothesis_model(features.z_train[keep], features.x_train[keep], features.z_val, features.x_val, codec,
                                dynamics.dynamics, max_examples=config.hypothesis_examples or None, seed=config.seed,
                                mirrored=mirrored, x_train_seqs=training_runs(features, rows))


def training_runs(features: Features, rows: Tensor | None = None) -> list[Tensor]:
    """The true pose sequences of the training set (``features.xs_train``), cut where ``rows`` (Tensor[N] bool
    over the training rows, in sequence order) leaves frames out: every maximal run of consecutive kept frames
    (all frames when ``rows`` is None). Frames without a silhouette stay: their poses are still true."""
    if rows is None:
        return list(features.xs_train)
    keep = rows.detach().cpu().bool()
    if keep.numel() != sum(int(s.shape[0]) for s in features.xs_train):
        raise ValueError(f"'rows' must hold one flag per training row ({sum(int(s.shape[0]) for s in features.xs_train)}), "
                         f"got {keep.numel()}")
    flags = keep.split([int(s.shape[0]) for s in features.xs_train])
    return [seq[a:e] for seq, f in zip(features.xs_train, flags) for a, e in _runs(f.tolist())]


def mode_window_errors(tracker: Tracker, windows: Sequence[SelectionWindow], mode: str, hypotheses: int
                       ) -> list[float]:
    """The error of every selection window tracked in a multiple-hypothesis ``mode`` from an automatic start (no
    initial poses: how the mode runs by default; :func:`window_error` then scores it like every competitor)."""
    return [window_error(tracker.track_observations(w.z, init="auto", mode=mode, hypotheses=hypotheses).x, w)
            for w in windows]


def decide_default_mode(errors: dict[str, float], shipped: str) -> tuple[str, str]:
    """What ``mode="auto"`` runs: ``"offline"`` when its selection error is no worse than the shipped regressor's
    single-hypothesis error, else ``"single"``; the verdict names both and warns when a peer beats the choice.

    Args:
        errors: selection errors (degrees) with ``shipped`` (``"joint"`` or ``"observation_only"``), optionally
            ``"offline"`` (absent: ``"single"``), and any peers (other keys).

    Example:
        >>> decide_default_mode({"joint": 5.0, "observation_only": 6.0, "offline": 4.0, "knn": 7.0}, "joint")[0]
        'offline'
        >>> decide_default_mode({"joint": 5.0, "observation_only": 6.0, "offline": 5.5}, "joint")[0]
        'single'
    """
    if shipped not in errors:
        raise ValueError(f"'errors' must hold the shipped model's ('{shipped}') selection error, got keys "
                         f"{sorted(errors)}")
    single, off = errors[shipped], errors.get("offline")
    mode = "offline" if off is not None and math.isfinite(off) and off <= single else "single"
    chosen = off if mode == "offline" else single
    peers = {k: v for k, v in errors.items() if k not in ("joint", "observation_only", "offline")}
    why = (f"offline {off:.2f} deg vs single-hypothesis {shipped} {single:.2f} deg" if off is not None
           else "no multiple-hypothesis mode was scored")
    verdict = f"default mode {mode} ({why})"
    if peers:
        best = min(peers, key=peers.get)
        if peers[best] < chosen:
            verdict += (f". WARNING: the peer {best} ({peers[best]:.2f} deg) beats the default mode ({chosen:.2f} deg) "
                        "on the selection data")
        else:
            verdict += f"; best peer {best} {peers[best]:.2f} deg ({chosen / max(peers[best], 1e-9):.2f}x)"
    return mode, verdict


def select_model(problem: JointProblem, search: JointSearch, observation_split: SparseKernelRegressor,
                 peers_split: dict | None = None, hypothesis_split=None) -> Selection:
    """Score the competitors on the selection data and apply :func:`decide_shipped`.

    Args:
        problem: the joint problem (its selection windows).
        search: the joint search (its chosen setting's fit on the selection split and that fit's window errors).
        observation_split: the observation-only regressor fitted on the selection split
            (:func:`fit_observation_split`), tracked as a tracker's regressor.
        peers_split: {name: Peer} fitted on the selection split (``Peer.predict(z) -> x``), scored per frame.
        hypothesis_split: a :class:`~torchsil.learning.hypothesis_model.HypothesisModel` whose examples are the
            selection split's (no held-out frame among them): the offline mode is then scored too
            (:func:`mode_window_errors`, ``config.hypotheses`` candidates) and decides the default mode
            (:func:`decide_default_mode`).

    Returns:
        the :class:`Selection`.
    """
    windows = problem.selection.windows
    window_errors = {"joint": list(search.window_errors), "observation_only": problem.window_errors(observation_split)}
    copy_choice = {}
    if hypothesis_split is not None:
        tracker = problem.make_tracker(search.cv_regressor)
        tracker.hypothesis_model = hypothesis_split
        copy_choice, window_errors["offline"] = choose_copy_penalty(tracker, windows, problem.config.hypotheses)
    for name, peer in (peers_split or {}).items():
        window_errors[name] = [window_error(peer.predict(w.z), w) for w in windows]
    errors = {k: round(selection_score(windows, v), 4) for k, v in window_errors.items()}
    shipped, verdict = decide_shipped({k: v for k, v in errors.items() if k != "offline"})
    default_mode, mode_verdict = decide_default_mode(errors, shipped)
    return Selection(method=problem.selection.method, windows=problem.selection.describe(), errors=errors,
                     window_errors={k: [round(e, 4) for e in v] for k, v in window_errors.items()},
                     shipped=shipped, verdict=verdict, default_mode=default_mode, mode_verdict=mode_verdict,
                     copy_penalty=copy_choice)


def choose_copy_penalty(tracker: Tracker, windows: Sequence[SelectionWindow], hypotheses: int
                        ) -> tuple[dict, list[float]]:
    """The copied mirrors' penalty δ of the tracker's hypothesis model, checked on the selection data: the offline
    mode's window errors (:func:`mode_window_errors`) at the validation likelihood's δ
    (:func:`torchsil.runtime.hypotheses.calibrate_copy_penalty`) and at δ = 0; the lower selection score wins and is
    left in the model (δ = 0 on a tie).

    Why both: a copy is a wrong vote where the examples hold the mirrored pose's own render, which the validation
    likelihood sees, but it is also the only example of a pose the training set shows only mirrored (the other
    phase of a gait cycle, the other turn), which the held-out stretches of the training motions see: on the default
    data the validation chose δ = 1 for the selection split's model, under which the held-out run stretches went
    from 0.3° to 13° (the legs swapped), so the selection keeps δ = 0 there.

    Returns:
        ({"validation_likelihood": δ, "scores": {δ: selection score}, "chosen": δ} (``scores`` empty when the
        likelihood chose 0: nothing to check; the whole dict empty without copied mirrors), the chosen δ's window
        errors). The pipeline gives the shipped hypothesis model ``chosen``, so a δ the selection never saw is
        never shipped.
    """
    model = tracker.hypothesis_model
    errors = mode_window_errors(tracker, windows, "offline", hypotheses)
    delta = float(model.copy_penalty)
    if not bool(model.mirror_candidates):
        return {}, errors
    if delta == 0.0:
        return {"validation_likelihood": 0.0, "scores": {}, "chosen": 0.0}, errors
    model.copy_penalty.fill_(0.0)
    errors0 = mode_window_errors(tracker, windows, "offline", hypotheses)
    s_delta, s_zero = selection_score(windows, errors), selection_score(windows, errors0)
    chosen = delta if s_delta < s_zero else 0.0
    model.copy_penalty.fill_(chosen)
    return ({"validation_likelihood": delta, "scores": {f"{delta:g}": round(s_delta, 4), "0": round(s_zero, 4)},
             "chosen": chosen}, errors if chosen else errors0)


def as_joint_form(regressor: SparseKernelRegressor) -> SparseKernelRegressor:
    """The observation-only regressor written as a joint one: β_x = 0 (K_x ≡ 1), C = 0, the same z-centres,
    weights, linear term and bias, ``observation_only=False``. Its forward equals ``regressor``'s for every x̂ (exp(-0) = 1,
    0·x̂ = 0), and it is what the joint-regressor paths (``Tracker.step``, the ONNX step graph, which folds the
    kernel over [x̂, z]) take.

    Raises:
        ValueError: ``regressor`` is not observation-only.
    """
    if not isinstance(regressor, SparseKernelRegressor) or not regressor.observation_only:
        raise ValueError("'regressor' must be an observation-only SparseKernelRegressor")
    r = regressor
    return SparseKernelRegressor(torch.zeros_like(r.x_k), r.z_k, r.D, torch.zeros_like(r.C), r.bias,
                                 torch.zeros((), dtype=r.x_k.dtype, device=r.x_k.device), r.beta_z,
                                 observation_only=False, normalise=r.normalise, L=r.L)


def shipped_tracker(problem: JointProblem, selection: Selection, joint_tracker: Tracker) -> Tracker:
    """The tracker to ship: ``joint_tracker`` itself, or (``selection.shipped == "observation_only"``) one whose
    regressor is the observation-only regressor (fitted on everything) in joint form (:func:`as_joint_form`:
    β_x = 0, C = 0, so it tracks exactly as observation-only and exports like any joint regressor), its track-loss
    floor measured on its own validation track as the joint one's is."""
    if selection.shipped == "joint":
        return joint_tracker
    if selection.shipped != "observation_only":
        raise ValueError(f"'selection.shipped' must be 'joint' or 'observation_only', got {selection.shipped!r}")
    obs, f = as_joint_form(problem.observation_regressor), problem.features
    act = problem.make_tracker(obs).track_observations(f.z_val, init=f.x_val[:2], reinit=False).total_activity
    floor = float(torch.quantile(act.double(), 0.01)) * 1e-3
    return problem.with_activity_floor(floor).make_tracker(obs)
