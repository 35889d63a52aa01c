"""The whole training and evaluation pipeline behind ``train.py`` (METHOD.md §1-7), as a sequence of stages.

Each stage is a function of the config and earlier stages' results (frozen dataclasses), timed, with its
progress bar; each runs alone (see tests/training):

1. :func:`~torchsil.training.data.load_data`: train / validation / test motions (resampled to one fps; looping
   clips repeated) and the pose channels (:class:`PoseCodec`) chosen on the training motions;
2. :func:`~torchsil.training.data.render_sets`: every training frame from ``views`` camera azimuths, validation
   and test from one camera;
3. :func:`~torchsil.training.data.fit_training_descriptor`, :func:`~torchsil.training.data.describe_silhouettes`:
   the descriptor's codebook on training shape contexts; every silhouette described (z);
4. :func:`~torchsil.training.dynamics_fit.fit_dynamics_stage`: the dynamics (λ by validation);
5. :func:`~torchsil.training.observation_fit.fit_observation_model`: the observation-only RVM (β_z, ν by validation);
6. :func:`~torchsil.training.baselines.fit_peer_models`: the per-frame peers (knn, knn_median, ridge, mlp) on the
   same training pairs;
7. :func:`~torchsil.training.joint_search.search_joint`: the joint regressor: training pairs from the dynamics and
   tangent-weighted jitter, hyperparameters by closed-loop tracking error on the selection data (validation
   windows + held-out stretches of the training motions, :func:`~torchsil.training.selection_data.selection_split`);
8. :func:`~torchsil.training.shipping.select_model`: joint vs observation-only vs the peers on the selection
   data (all fitted without the held-out frames); the joint model is shipped only when it beats both; the offline
   multiple-hypothesis mode (examples from the selection split only; with ``mirror_examples`` their rendered
   mirrors, :func:`~torchsil.training.data.mirror_features`) is scored there too and becomes the tracker's
   ``default_mode`` unless the single-hypothesis tracker beats it; the copied mirrors' penalty that the
   validation likelihood chose is kept only if it tracks the selection data better than none
   (:func:`~torchsil.training.shipping.choose_copy_penalty`);
9. :func:`~torchsil.training.closed_loop_refits.refit_closed_loop`: rounds on the states the tracker itself visits
   (METHOD.md §8, closed-loop drift), only when the joint model is shipped (the selection scores the search's
   own fit, so the rounds cannot change what is shipped);
10. :mod:`~torchsil.training.evaluation`: the test sequence against the dynamics-only, observation-only and
   mean-pose baselines and the peers; then the hypothesis model
   (:func:`~torchsil.training.hypothesis_stage.hypothesis_stage`: the training examples and the scores' noise scales) is
   attached; automatic initialisation of the shipped tracker in its default mode over start frames; the
   multiple-hypothesis modes from an automatic start (:func:`~torchsil.training.evaluation.evaluate_modes`);
   optionally the damping sweep (fig. 3); the default-mode track rendered back and compared with the test renders
   (:func:`~torchsil.tracking.quality.reference_reprojection_iou`: the reference for a video's reprojection IoU);
11. :mod:`~torchsil.training.report`: ``report.json``, ``model.pt`` and the plots.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch
from tqdm.auto import tqdm

from torchsil.mocap.pose import angle_error
from torchsil.tracking.quality import reference_reprojection_iou
from torchsil.render.framing import training_framing
from torchsil.runtime.atomic import output_set
from torchsil.runtime.stages import StageTimer
from torchsil.tracking.tracker import Tracker
from torchsil.training.baselines import fit_peer_models
from torchsil.training.config import (DEFAULT_TEST, DEFAULT_TRAIN, DEFAULT_VAL, TrainConfig, add_config_arguments,
                                      config_from_args)
from torchsil.training.domain_gap import check_appearance_config, domain_gap_report
from torchsil.training.data import (describe_silhouettes, fit_training_descriptor, load_data, mirror_features,
                                    render_sets)
from torchsil.training.evaluation import evaluate, evaluate_modes, measure_autoinit, sweep_damping
from torchsil.training.report import build_report, save_outputs, stale_plots, summary_table, write_json
from torchsil.training.closed_loop_refits import refit_closed_loop, refit_skip_reason
from torchsil.training.dynamics_fit import fit_dynamics_stage, reference_widths
from torchsil.training.hypothesis_stage import hypothesis_stage
from torchsil.training.joint_problem import joint_problem
from torchsil.training.joint_search import search_joint
from torchsil.training.observation_fit import fit_observation_model, fit_observation_split
from torchsil.training.selection_data import selection_split
from torchsil.training.shipping import select_model, shipped_tracker

__all__ = ["TrainConfig", "train", "summary_table", "reference_widths", "add_config_arguments", "config_from_args",
           "DEFAULT_TRAIN", "DEFAULT_VAL", "DEFAULT_TEST"]


def train(config: TrainConfig | None = None, *, progress: bool = True) -> tuple[Tracker, dict]:
    """Train and evaluate a tracker; write model.pt, report.json and plots to ``config.out``.

    Args:
        config: the settings (default: :class:`TrainConfig`'s defaults); validated first.
        progress: show tqdm progress bars (the stage announcements are printed either way).

    Returns:
        the shipped tracker (the joint one, or the observation-only fallback: report ``selection.shipped``) and
        the report (the content of report.json).
    """
    cfg = config or TrainConfig()
    if not isinstance(cfg, TrainConfig):
        raise TypeError(f"'config' must be a TrainConfig, got {type(cfg).__name__} instead")
    cfg.validate()
    check_appearance_config(cfg)
    torch.manual_seed(cfg.seed)
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    timer = StageTimer(announce=lambda name: tqdm.write(f"[torchsil] {name} ..."))

    with timer.stage("load motions"):
        data = load_data(cfg, progress=progress)
    with timer.stage("render silhouettes"):
        renders = render_sets(cfg, data, progress=progress)
    with timer.stage("fit descriptor"):
        descriptor = fit_training_descriptor(cfg, renders, progress=progress)
    with timer.stage("describe silhouettes"):
        features = describe_silhouettes(cfg, renders, descriptor)
    with timer.stage("fit dynamics"):
        dynamics = fit_dynamics_stage(cfg, features)
    # kernel width scales: β_x0 from the dynamics' one-step errors (the x-kernel must tolerate them),
    # β_z0 from the median pairwise descriptor distance; the CV grids multiply these
    beta_x0, beta_z0 = reference_widths(features.xs_train, features.z_train, dynamics.dynamics, seed=cfg.seed)
    with timer.stage("fit observation-only RVM"):
        observation = fit_observation_model(cfg, features, beta_z0, progress=progress)
    with timer.stage("fit peers"):
        peers = fit_peer_models(cfg, features)
    split = selection_split(cfg, features)
    problem = joint_problem(cfg, features, dynamics, observation, data.codec, beta_x0, beta_z0, split)
    with timer.stage("fit joint regressor (cross-validation)"):
        search = search_joint(problem, progress=progress)
    mirrors = None
    if cfg.mirror_examples:
        with timer.stage("render mirrors"):
            mirrors = mirror_features(cfg, data, renders, features, progress=progress)
    with timer.stage("model selection"):
        held_out = not bool(split.fit_rows.all())
        peers_split = fit_peer_models(cfg, features, rows=split.fit_rows) if held_out else peers
        hypothesis_split, _ = hypothesis_stage(cfg, features, renders.train.empty, data.codec, dynamics,
                                               rows=split.fit_rows, mirrors=mirrors)  # no held-out frame among them
        selection = select_model(problem, search, fit_observation_split(problem, observation), peers_split.peers,
                                 hypothesis_split)
    with timer.stage("closed-loop refits"):  # they refine the joint model only, so only when it is shipped
        refits = refit_closed_loop(problem, search, skip=refit_skip_reason(selection))
    joint_tracker = problem.with_activity_floor(refits.activity_floor).make_tracker(refits.regressor)
    tracker = shipped_tracker(problem, selection, joint_tracker)
    tqdm.write(f"[torchsil] {selection.verdict}")
    tqdm.write(f"[torchsil] {selection.mode_verdict}")

    with timer.stage("evaluate"):
        evaluation = evaluate(joint_tracker, features, peers.peers, shipped=tracker)
    shipped_error = evaluation.error_deg["joint"] if evaluation.shipped is None else \
        angle_error(evaluation.shipped.x, features.x_test)
    with timer.stage("fit hypothesis model"):
        hypothesis_model, hypothesis_info = hypothesis_stage(cfg, features, renders.train.empty, data.codec, dynamics,
                                                             mirrors=mirrors)
        if selection.copy_penalty:  # the selection data overruled or confirmed the validation likelihood's δ
            hypothesis_model.copy_penalty.fill_(selection.copy_penalty["chosen"])
            hypothesis_info = {**hypothesis_info, "copy_penalty_likelihood": hypothesis_info["copy_penalty"],
                               "copy_penalty": selection.copy_penalty["chosen"]}
        tracker.hypothesis_model = hypothesis_model
        tracker.config = replace(tracker.config, default_mode=selection.default_mode)
    with timer.stage("automatic initialisation"):  # of the shipped tracker in its default mode
        autoinit = measure_autoinit(tracker, features, shipped_error, stride=cfg.autoinit_stride, progress=progress,
                                    mode=selection.default_mode, hypotheses=cfg.hypotheses)
    with timer.stage("evaluate tracking modes"):
        modes = evaluate_modes(tracker, features, hypotheses=cfg.hypotheses, progress=progress)
    damping_rows: list[dict] = []
    if cfg.sweep_damping:
        with timer.stage("damping sweep (fig. 3)"):
            damping_rows = sweep_damping(problem.with_activity_floor(refits.activity_floor), search.params,
                                         progress=progress)

    with timer.stage("reprojection IoU (reference)"):
        # the track a user gets: the shipped tracker in its default mode from an automatic start (what a video's
        # per-frame reprojection IoU is read against)
        reprojection = reference_reprojection_iou(tracker, autoinit.full.x, renders.test.masks, camera=renders.camera)

    with timer.stage("training framing"):  # stored in model.pt and meta.json: tracking never renders to find it
        tracker.framing = training_framing(data.codec, renders.camera)
    with timer.stage("domain gap"):
        gap = domain_gap_report(cfg, tracker, features)
    report = build_report(cfg, data=data, renders=renders, features=features, dynamics=dynamics,
                          widths=(beta_x0, beta_z0), observation=observation, search=search, refits=refits,
                          tracker=tracker, evaluation=evaluation, autoinit=autoinit, damping_sweep=damping_rows,
                          peers=peers, selection=selection)
    report["domain_gap"] = gap
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    # model.pt, report.json and the plots are one output set: renamed in together, or (on an error or an
    # interrupt) none is and the earlier run's files stay
    with output_set([out / "model.pt", out / "report.json"], remove=stale_plots(out, sweep=bool(damping_rows))) \
            as outs:
        with timer.stage("save"):
            save_outputs(cfg, tracker, renders=renders, features=features, evaluation=evaluation,
                         damping_sweep=damping_rows, outs=outs)
        report["test"]["tracking_modes"] = modes
        report["hypotheses"] = {"candidates": cfg.hypotheses, **hypothesis_info}
        report["test"]["reprojection_iou"] = reprojection  # the reference for a video's per-frame reprojection_iou
        report["timings_s"] = {**timer.times, "total": timer.total()}
        write_json(out / "report.json", report, outs=outs)
    return tracker, report
