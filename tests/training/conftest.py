"""The stage chain shared by tests/training: train()'s stage calls one by one on the shared tiny config."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from torchsil.mocap.pose import angle_error
from torchsil.training import baselines as B, data as D, evaluation as E
from torchsil.training.closed_loop_refits import refit_closed_loop, refit_skip_reason
from torchsil.training.dynamics_fit import fit_dynamics_stage, reference_widths
from torchsil.training.hypothesis_stage import hypothesis_stage
from torchsil.training.joint_problem import joint_problem
from torchsil.training.joint_search import search_joint
from torchsil.training.observation_fit import fit_observation_model, fit_observation_split
from torchsil.training.selection_data import selection_split
from torchsil.training.shipping import select_model, shipped_tracker


@pytest.fixture(scope="session")
def chain(tiny_training, tmp_path_factory) -> dict:
    cfg = dataclasses.replace(tiny_training.config, out=str(tmp_path_factory.mktemp("stages")))
    torch.manual_seed(cfg.seed)  # as train() does
    r: dict = {"config": cfg}
    r["data"] = D.load_data(cfg, progress=False)
    r["renders"] = D.render_sets(cfg, r["data"], progress=False)
    r["descriptor"] = D.fit_training_descriptor(cfg, r["renders"], progress=False)
    r["features"] = D.describe_silhouettes(cfg, r["renders"], r["descriptor"])
    r["dynamics"] = fit_dynamics_stage(cfg, r["features"])
    r["widths"] = reference_widths(r["features"].xs_train, r["features"].z_train, r["dynamics"].dynamics,
                                   seed=cfg.seed)
    r["observation"] = fit_observation_model(cfg, r["features"], r["widths"][1], progress=False)
    r["peers"] = B.fit_peer_models(cfg, r["features"])
    r["split"] = selection_split(cfg, r["features"])
    r["problem"] = joint_problem(cfg, r["features"], r["dynamics"], r["observation"], r["data"].codec,
                                 *r["widths"], r["split"])
    r["search"] = search_joint(r["problem"], progress=False)
    r["refits_run"] = refit_closed_loop(r["problem"], r["search"])  # the rounds, whatever is shipped
    r["obs_split"] = fit_observation_split(r["problem"], r["observation"])
    r["peers_split"] = B.fit_peer_models(cfg, r["features"], rows=r["split"].fit_rows)
    r["mirrors"] = D.mirror_features(cfg, r["data"], r["renders"], r["features"], progress=False) \
        if cfg.mirror_examples else None
    r["rendered_mirrors"] = r["mirrors"] if r["mirrors"] is not None else \
        D.mirror_features(cfg, r["data"], r["renders"], r["features"], progress=False)
    r["hypothesis_split"] = hypothesis_stage(cfg, r["features"], r["renders"].train.empty, r["data"].codec,
                                             r["dynamics"], rows=r["split"].fit_rows, mirrors=r["mirrors"]).model
    r["selection"] = select_model(r["problem"], r["search"], r["obs_split"], r["peers_split"].peers,
                                  r["hypothesis_split"])
    skip = refit_skip_reason(r["selection"])  # as train(): the rounds only for a shipped joint model
    r["refits"] = r["refits_run"] if skip is None else refit_closed_loop(r["problem"], r["search"], skip=skip)
    r["joint_tracker"] = r["problem"].with_activity_floor(r["refits"].activity_floor).make_tracker(
        r["refits"].regressor)
    r["tracker"] = shipped_tracker(r["problem"], r["selection"], r["joint_tracker"])
    r["evaluation"] = E.evaluate(r["joint_tracker"], r["features"], r["peers"].peers, shipped=r["tracker"])
    ev = r["evaluation"]
    ref = ev.error_deg["joint"] if ev.shipped is None else angle_error(ev.shipped.x, r["features"].x_test)
    r["hypothesis_model"] = hypothesis_stage(cfg, r["features"], r["renders"].train.empty, r["data"].codec,
                                             r["dynamics"], mirrors=r["mirrors"]).model
    r["tracker"].hypothesis_model = r["hypothesis_model"]
    r["tracker"].config = dataclasses.replace(r["tracker"].config, default_mode=r["selection"].default_mode)
    r["autoinit"] = E.measure_autoinit(r["tracker"], r["features"], ref, stride=cfg.autoinit_stride, progress=False,
                                       mode=r["selection"].default_mode, hypotheses=cfg.hypotheses)
    return r
