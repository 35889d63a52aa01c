"""The joint regressor's hyperparameter search (METHOD.md §8, paper §4.2): coordinate sweeps scored on the
selection data (:mod:`~torchsil.training.selection_data`), the chosen setting refitted on everything.

``search_joint``  (β_x, β_z) jointly, then the heading weight, C, and ν (the largest ν within
                  ``sparsity_tolerance`` of the best selection error) → :class:`JointSearch`
``TrialResult``   one fitted setting of the search: its selection error, regressor, info and window errors
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

from tqdm.auto import tqdm

from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.learning.regressor_fit import KernelDesign
from torchsil.training.config import TrainConfig
from torchsil.training.joint_problem import JointProblem
from torchsil.training.selection_data import SelectionWindow
from torchsil.training.sparsity import Trial, sparsest_within

__all__ = ["JointSearch", "TrialResult", "search_joint"]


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


class TrialResult(NamedTuple):
    """One setting of the search fitted on the selection split: its selection error, the regressor (``None``: the
    fit failed, the error is inf), the fit's info and the error of every selection window."""

    error: float
    regressor: SparseKernelRegressor | None
    info: dict
    window_errors: list[float]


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


def _signature(params: dict) -> str:
    """A setting as a key: the same hyperparameters give the same string."""
    return json.dumps(params, sort_keys=True, default=str)


def _start(cfg: TrainConfig) -> dict:
    """The search's first setting: β_x scale 1, the first heading weight, the middle β_z scale and ν, the first C."""
    return {"beta_x_scale": 1.0, "heading_weight": cfg.heading_weights[0],
            "beta_z_scale": cfg.beta_z_scales[len(cfg.beta_z_scales) // 2], "nu": cfg.nus[len(cfg.nus) // 2],
            "C": cfg.dampings[0]}


def _sweeps(cfg: TrainConfig) -> list[tuple[tuple[str, ...], list[tuple]]]:
    """The sweeps in order, each (the hyperparameters it sets, the values tried): the kernel widths jointly, the
    heading weight, C, ν."""
    return [(("beta_x_scale", "beta_z_scale"), [(a, b) for a in cfg.beta_x_scales for b in cfg.beta_z_scales]),
            (("heading_weight",), [(v,) for v in cfg.heading_weights]), (("C",), [(v,) for v in cfg.dampings]),
            (("nu",), [(v,) for v in cfg.nus])]


def _fit_trial(problem: JointProblem, trial: dict, designs: dict[tuple, KernelDesign], centre: dict) -> TrialResult:
    """Fit one setting on the selection split through the design of its kernel widths (built once and kept in
    ``designs``, which holds only this setting's and the sweep centre's widths) and score it; a failed fit scores
    inf."""
    widths = _widths_key(trial)
    for k in [k for k in designs if k not in (widths, _widths_key(centre))]:  # bound memory
        del designs[k]
    try:
        if widths not in designs:
            designs[widths] = problem.design(trial)
        reg, info = problem.fit(trial, None, cv=True, design=designs[widths])
        err, errs = problem.selection_error(reg)
    except FloatingPointError:
        return TrialResult(math.inf, None, {}, [math.inf] * len(problem.selection.windows))
    return TrialResult(err, reg, info, errs)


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
    params, sweeps = _start(cfg), _sweeps(cfg)
    seen: dict[str, TrialResult] = {}
    designs: dict = {}  # kernel widths -> KernelDesign: the C and ν sweeps refit at the centre's widths
    rows: list[dict] = []
    bar = tqdm(total=sum(len(v) for _, v in sweeps), desc="cv joint", disable=not progress)
    for keys, values in sweeps:
        trials = []
        for v in values:
            trial = dict(params, **dict(zip(keys, v)))
            sig = _signature(trial)
            if sig not in seen:
                seen[sig] = result = _fit_trial(problem, trial, designs, params)
                rows.append(_trial_row(trial, result.regressor, result.error, problem.selection.windows,
                                       result.window_errors))
            trials.append(Trial(seen[sig].error, trial["nu"], trial))
            bar.update(1)
        if keys == ("nu",):  # sparsity: the largest ν within tolerance of the best validation error
            params = dict(sparsest_within(trials, cfg.sparsity_tolerance).value)
        else:
            params = dict(min(trials, key=lambda t: t.error).value)
    bar.close()
    return _chosen(problem, dict(params), seen[_signature(params)], rows)


def _chosen(problem: JointProblem, chosen: dict, best: TrialResult, rows: list[dict]) -> JointSearch:
    """The search's result: the chosen setting refitted on all training frames (the search's own fit when nothing
    is held out) and validated."""
    if best.regressor is None:
        raise FloatingPointError("every joint-regressor setting failed; widen the kernel grids")
    if problem.cv_pairs is problem.base_pairs:  # nothing held out: the search's fit is the full fit
        regressor, info = best.regressor, best.info
    else:
        regressor, info = problem.fit(chosen, None)
    return JointSearch(params=chosen, regressor=regressor, info=info, val_error=problem.validate(regressor),
                       cv_rows=rows, cv_regressor=best.regressor, selection_error=best.error,
                       window_errors=best.window_errors)
