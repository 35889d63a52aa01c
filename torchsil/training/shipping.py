"""What training ships (METHOD.md §5-8): the regressor (joint or observation-only), the tracker's default mode and
the copied mirrors' penalty, each decided on the selection data (:mod:`~torchsil.training.selection_data`).

``select_model``         score every competitor on the selection windows and decide → :class:`Selection`
``decide_shipped``       the shipping rule on selection errors → :class:`Decision`
``decide_default_mode``  what ``mode="auto"`` runs → :class:`Decision`
``mode_window_errors``   the selection windows tracked in a multiple-hypothesis mode from an automatic start
``choose_copy_penalty``  the hypothesis model's copy penalty δ checked against δ = 0 → :class:`CopyPenaltyChoice`
``as_joint_form``        the observation-only regressor written as a joint one (β_x = 0, C = 0)
``shipped_tracker``      the tracker to ship: the joint one, or the observation-only fallback in joint form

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
examples those of the selection split only (:func:`~torchsil.training.hypothesis_stage.hypothesis_stage` with
``rows``: no held-out frame is an example, so it cannot look its answer up). It is the tracker's
``TrackerConfig.default_mode`` (what ``mode="auto"`` runs) unless the shipped regressor's single-hypothesis error
there is lower; a peer that beats the chosen mode is a WARNING in the verdict.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import torch

from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.tracking.tracker import Tracker
from torchsil.training.joint_problem import JointProblem
from torchsil.training.joint_search import JointSearch
from torchsil.training.selection_data import SelectionWindow, selection_score, window_error

__all__ = ["Selection", "Decision", "CopyPenaltyChoice", "select_model", "decide_shipped", "decide_default_mode",
           "mode_window_errors", "choose_copy_penalty", "as_joint_form", "shipped_tracker"]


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


class Decision(NamedTuple):
    """A decision on selection errors: what was chosen and the verdict (one line naming the errors behind it)."""

    choice: str
    verdict: str


class CopyPenaltyChoice(NamedTuple):
    """:func:`choose_copy_penalty`'s result: ``record`` ({"validation_likelihood": δ, "scores": {δ: selection
    score}, "chosen": δ}; ``scores`` empty when the likelihood chose 0, the whole dict empty without copied mirrors)
    and the offline mode's window errors at the chosen δ."""

    record: dict
    window_errors: list[float]


def decide_shipped(errors: dict[str, float]) -> Decision:
    """The shipping rule on selection errors (module docstring).

    Args:
        errors: ``joint``, ``observation_only`` and any peers (other keys) → selection error (degrees).

    Returns:
        (``"joint"`` or ``"observation_only"``, the verdict: one line naming every competitor's error).

    Example:
        >>> decide_shipped({"joint": 5.0, "observation_only": 6.0, "knn": 7.0}).choice
        'joint'
        >>> decide_shipped({"joint": 5.0, "observation_only": 6.0, "knn": 4.0}).choice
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
    return Decision(shipped, verdict)


def mode_window_errors(tracker: Tracker, windows: Sequence[SelectionWindow], mode: str, hypotheses: int
                       ) -> list[float]:
    """The error of every selection window tracked in a multiple-hypothesis ``mode`` from an automatic start (no
    initial poses: how the mode runs by default; :func:`~torchsil.training.selection_data.window_error` then scores
    it like every competitor)."""
    return [window_error(tracker.track_observations(w.z, init="auto", mode=mode, hypotheses=hypotheses).x, w)
            for w in windows]


def decide_default_mode(errors: dict[str, float], shipped: str) -> Decision:
    """What ``mode="auto"`` runs: ``"offline"`` when its selection error is no worse than the shipped regressor's
    single-hypothesis error, else ``"single"``; the verdict names both and warns when a peer beats the choice.

    Args:
        errors: selection errors (degrees) with ``shipped`` (``"joint"`` or ``"observation_only"``), optionally
            ``"offline"`` (absent: ``"single"``), and any peers (other keys).

    Example:
        >>> decide_default_mode({"joint": 5.0, "observation_only": 6.0, "offline": 4.0, "knn": 7.0}, "joint").choice
        'offline'
        >>> decide_default_mode({"joint": 5.0, "observation_only": 6.0, "offline": 5.5}, "joint").choice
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
    return Decision(mode, verdict)


def choose_copy_penalty(tracker: Tracker, windows: Sequence[SelectionWindow], hypotheses: int) -> CopyPenaltyChoice:
    """The copied mirrors' penalty δ of the tracker's hypothesis model, checked on the selection data: the offline
    mode's window errors (:func:`mode_window_errors`) at the validation likelihood's δ
    (:func:`torchsil.runtime.calibration.calibrate_copy_penalty`) and at δ = 0; the lower selection score wins and is
    left in the model (δ = 0 on a tie).

    Why both: a copy is a wrong vote where the examples hold the mirrored pose's own render, which the validation
    likelihood sees, but it is also the only example of a pose the training set shows only mirrored (the other
    phase of a gait cycle, the other turn), which the held-out stretches of the training motions see: on the default
    data the validation chose δ = 1 for the selection split's model, under which the held-out run stretches went
    from 0.3° to 13° (the legs swapped), so the selection keeps δ = 0 there.

    Returns:
        the :class:`CopyPenaltyChoice`: its ``record`` {"validation_likelihood": δ, "scores": {δ: selection score},
        "chosen": δ} (``scores`` empty when the likelihood chose 0: nothing to check; the whole dict empty without
        copied mirrors) and the chosen δ's window errors. The pipeline gives the shipped hypothesis model
        ``chosen``, so a δ the selection never saw is never shipped.
    """
    model = tracker.hypothesis_model
    errors = mode_window_errors(tracker, windows, "offline", hypotheses)
    delta = float(model.copy_penalty)
    if not bool(model.mirror_candidates):
        return CopyPenaltyChoice({}, errors)
    if delta == 0.0:
        return CopyPenaltyChoice({"validation_likelihood": 0.0, "scores": {}, "chosen": 0.0}, errors)
    model.copy_penalty.fill_(0.0)
    errors0 = mode_window_errors(tracker, windows, "offline", hypotheses)
    s_delta, s_zero = selection_score(windows, errors), selection_score(windows, errors0)
    chosen = delta if s_delta < s_zero else 0.0
    model.copy_penalty.fill_(chosen)
    record = {"validation_likelihood": delta, "scores": {f"{delta:g}": round(s_delta, 4), "0": round(s_zero, 4)},
              "chosen": chosen}
    return CopyPenaltyChoice(record, errors if chosen else errors0)


def select_model(problem: JointProblem, search: JointSearch, observation_split: SparseKernelRegressor,
                 peers_split: dict | None = None, hypothesis_split=None) -> Selection:
    """Score the competitors on the selection data and apply :func:`decide_shipped`.

    Args:
        problem: the joint problem (its selection windows).
        search: the joint search (its chosen setting's fit on the selection split and that fit's window errors).
        observation_split: the observation-only regressor fitted on the selection split
            (:func:`~torchsil.training.observation_fit.fit_observation_split`), tracked as a tracker's regressor.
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
    shipped = decide_shipped({k: v for k, v in errors.items() if k != "offline"})
    default_mode = decide_default_mode(errors, shipped.choice)
    return Selection(method=problem.selection.method, windows=problem.selection.describe(), errors=errors,
                     window_errors={k: [round(e, 4) for e in v] for k, v in window_errors.items()},
                     shipped=shipped.choice, verdict=shipped.verdict, default_mode=default_mode.choice,
                     mode_verdict=default_mode.verdict, copy_penalty=copy_choice)


def as_joint_form(regressor: SparseKernelRegressor) -> SparseKernelRegressor:
    """The observation-only regressor written as a joint one: β_x = 0 (K_x ≡ 1), C = 0, the same z-centres,
    weights, linear term and bias, ``observation_only=False``. Its forward equals ``regressor``'s for every x̂
    (exp(-0) = 1, 0·x̂ = 0), and it is what the joint-regressor paths (``Tracker.step``, the ONNX step graph, which
    folds the kernel over [x̂, z]) take.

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
    floor measured on its own validation track as the joint one's is (:meth:`JointProblem.activity_floor`)."""
    if selection.shipped == "joint":
        return joint_tracker
    if selection.shipped != "observation_only":
        raise ValueError(f"'selection.shipped' must be 'joint' or 'observation_only', got {selection.shipped!r}")
    obs = as_joint_form(problem.observation_regressor)
    return problem.with_activity_floor(problem.activity_floor(obs)).make_tracker(obs)
