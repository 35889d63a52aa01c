"""The joint regressor's closed-loop refits (METHOD.md §8, closed-loop drift): rounds on the states the tracker itself
visits on the training sequences, kept only when they track the validation sequence better; then the track-loss
floor.

``refit_closed_loop``  the rounds and the floor → :class:`Refits`
``refit_skip_reason``  why the rounds are not run for a selection (they run only for a shipped joint model)
``closed_loop_x_hat``  the dynamics predictions a tracker makes on a training sequence (the refits' extra states)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from torch import Tensor

from torchsil._checks import check_param
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.tracking.tracker import Tracker, on_heading_circle
from torchsil.training.joint_problem import JointProblem
from torchsil.training.joint_search import JointSearch

if TYPE_CHECKING:
    from torchsil.training.shipping import Selection

__all__ = ["Refits", "refit_closed_loop", "refit_skip_reason", "closed_loop_x_hat"]


@dataclass(frozen=True)
class Refits:
    """The kept regressor after the closed-loop rounds, its validation error, one row per round (round 0: the
    search's) and the track-loss floor measured on the validation track."""

    regressor: SparseKernelRegressor
    info: dict
    val_error: float
    rows: list[dict]
    activity_floor: float


def closed_loop_x_hat(tracker: Tracker, z: Tensor, x_true: Tensor) -> Tensor:
    """Track a training sequence from its true first two poses; return the dynamics predictions it made."""
    res = tracker.track_observations(z, init=x_true[:2], reinit=False)
    xs = res.x
    x_hat = x_true.clone()
    x_hat[2:] = on_heading_circle(tracker.dynamics(xs[1:-1], xs[:-2]), tracker.config.heading_radius)
    return x_hat


def refit_skip_reason(selection: "Selection") -> str | None:
    """Why the closed-loop rounds are not run for this selection (``None``: they are, the joint model is shipped)."""
    return None if selection.shipped == "joint" else f"the selection ships {selection.shipped}, not the joint model"


def refit_closed_loop(problem: JointProblem, search: JointSearch, *, skip: str | None = None) -> Refits:
    """Up to ``config.closed_loop_rounds`` refits, each on the states the previous round's (kept) tracker visits
    on the training sequences (METHOD.md §8, closed-loop drift); a refit is kept only when it tracks the
    validation sequence better, and the rounds stop at the first refit that is not (a later round would start
    from the states of a tracker the selection rejected; rows say ``kept``). Then the track-loss floor: 1e-3 ×
    the 1 % quantile of the kept tracker's total kernel activity on its own validation track
    (:meth:`JointProblem.activity_floor`).

    ``skip``: run no round and say why in the rows (``{"round": 1, "skipped": skip}``). The pipeline skips them
    when the selection does not ship the joint model (:func:`~torchsil.training.shipping.decide_shipped` scores
    the search's own fit, not the refits, so the rounds cannot change what is shipped; they only refine the
    report's joint row): on the default data that is a tracking pass of every training sequence and a fit, about
    25 s, thrown away."""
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
    return Refits(regressor=regressor, info=info, val_error=best_err, rows=rows,
                  activity_floor=problem.activity_floor(regressor))
