"""train() end to end on the shared tiny config (tests/conftest.py: ``tiny_training``): outputs and report."""
from __future__ import annotations

import json

import pytest

from torchsil.tracking.model_io import load_model
from torchsil.tracking.tracker import Tracker
from torchsil.training.pipeline import TrainConfig, summary_table, train

REPORT_KEYS = ["torchsil_version", "config", "data", "test", "val", "selection", "n_relevance", "n_candidates",
               "observation_only", "peers", "autoinit", "hyperparameters", "dynamics", "cross_validation",
               "closed_loop_rounds", "descriptor",
               "damping_sweep", "machine", "domain_gap", "hypotheses", "timings_s"]
STAGES = ["load motions", "render silhouettes", "fit descriptor", "describe silhouettes", "fit dynamics",
          "fit observation-only RVM", "fit peers", "fit joint regressor (cross-validation)",
          "model selection", "closed-loop refits", "evaluate",  # + "render mirrors" before "model selection"
          "fit hypothesis model", "automatic initialisation", "evaluate tracking modes", "reprojection IoU (reference)",
          "training framing", "domain gap", "save", "total"]


def test_report_keys_and_files(tiny_training):
    report, out = tiny_training.report, tiny_training.out
    assert list(report) == REPORT_KEYS
    assert list(report["timings_s"]) == STAGES  # no damping sweep: sweep_damping is off
    assert all(v >= 0 for v in report["timings_s"].values())
    assert json.loads((out / "report.json").read_text()) == json.loads(json.dumps(report))
    for name in ("model.pt", "fig5_tracks.png", "fig2_activity.png", "strip.png"):
        assert (out / name).is_file(), name
    assert list(report["test"]["error_deg"]) == ["joint", "dynamics_only", "observation_only", "mean_pose", "peers"]
    assert set(report["hyperparameters"]) >= {"beta_x", "beta_z", "beta_x0", "beta_z0", "beta_x_scale",
                                              "heading_weight", "beta_z_scale", "nu", "C", "dynamics_lam",
                                              "activity_floor"}
    assert [r["round"] for r in report["closed_loop_rounds"]] == [0, 1]
    shipped = report["selection"]["shipped"]  # the rounds run only for a shipped joint model
    assert ("skipped" in report["closed_loop_rounds"][1]) == (shipped != "joint"), shipped
    rows = report["cross_validation"]
    # 1-value grids: one trial each, the observation-only RVM in both its forms (without / with L z)
    assert [r["model"] for r in rows] == ["observation_only", "observation_only", "joint"]
    assert [r["linear_z"] for r in rows[:2]] == [False, True]
    assert report["config"]["train"] == list(tiny_training.config.train)
    assert 0.0 <= report["autoinit"]["success_rate"] <= 1.0 and report["autoinit"]["starts"]
    obs = report["observation_only"]
    assert "relevance vectors (joint)" in summary_table(report)
    assert f"observation-only: {obs['n_relevance']} of {obs['n_candidates']}" in summary_table(report)
    assert isinstance(obs["linear_z"], bool) and (("with the linear term" in summary_table(report)) == obs["linear_z"])
    modes = report["test"]["tracking_modes"]  # measured from an automatic start, no initial poses
    assert list(modes) == ["offline", "online"] and all(v["error_deg"] > 0 for v in modes.values())
    assert report["hypotheses"]["examples"] > 0 and "offline" in summary_table(report)
    hyp = report["hypotheses"]  # the copy penalty and its validation likelihoods, the pi_d floor
    assert max(hyp["copy_log_likelihood"].values()) == hyp["copy_log_likelihood"][f"{hyp['copy_penalty']:g}"]
    assert f"copied mirrors weighed exp(-{hyp['copy_penalty']:g})" in summary_table(report)
    ref = report["test"]["reprojection_iou"]  # the shipped track rendered back against the test renders
    assert set(ref) >= {"median", "p10", "frac_below", "frames"} and 0.0 < ref["median"] <= 1.0


def test_joint_tracker_beats_dynamics_only(tiny_training):
    e = tiny_training.report["test"]["error_deg"]
    assert e["joint"] < e["dynamics_only"], e


def test_model_round_trips(tiny_training):
    tracker = load_model(tiny_training.out / "model.pt")
    assert isinstance(tracker, Tracker) and isinstance(tiny_training.tracker, Tracker)
    assert tracker.config == tiny_training.tracker.config
    assert tracker.config.activity_floor == tiny_training.report["hyperparameters"]["activity_floor"] >= 0
    report = tiny_training.report  # model.pt holds the shipped model (n_relevance: the joint model's)
    shipped = "n_relevance" if report["selection"]["shipped"] == "joint" else "observation_only"
    expected = report["n_relevance"] if shipped == "n_relevance" else report["observation_only"]["n_relevance"]
    assert tracker.regressor.num_relevance == expected


def test_train_checks_its_config(tmp_path):
    with pytest.raises(TypeError, match="'config'"):
        train({"views": 2})
    with pytest.raises(ValueError, match="'views'"):
        train(TrainConfig(views=0, out=str(tmp_path)))
    with pytest.raises(ValueError, match="'obs_linear_z' parameter must be one of"):
        train(TrainConfig(obs_linear_z="maybe", out=str(tmp_path)))
    assert not any(tmp_path.iterdir())  # nothing written before the config is checked


PEERS = ["knn", "knn_median", "ridge", "mlp"]


def test_report_peers_selection_autoinit(tiny_training):
    report = tiny_training.report
    t = report["test"]
    assert list(t["error_deg"]["peers"]) == PEERS and list(report["peers"]) == PEERS
    assert list(t["heading_rms_deg"]) == ["joint", "dynamics_only", "observation_only", "mean_pose", "peers"]
    assert list(t["heading_rms_deg"]["peers"]) == PEERS
    assert all(v >= 0 for v in t["heading_rms_deg"]["peers"].values())
    sel = report["selection"]
    assert sel["shipped"] in ("joint", "observation_only") and sel["shipped"] in sel["verdict"]
    assert t["shipped"]["model"] == sel["shipped"]
    assert set(sel["errors_deg"]) == {"joint", "observation_only", "offline", *PEERS}
    groups = {w["group"] for w in sel["windows"]}
    assert groups == {"val", "holdout"}, sel["windows"]  # the tiny config holds 20 % of each motion out
    assert all(len(v) == len(sel["windows"]) for v in sel["window_errors_deg"].values())
    assert sel["per_trial"] and all("selection_error_deg" in r for r in sel["per_trial"])
    # the rule: the joint model is shipped only when it beats observation-only and every peer on the selection data
    err = sel["errors_deg"]
    joint_wins = err["joint"] < err["observation_only"] and err["joint"] <= min(err[k] for k in PEERS)
    assert sel["shipped"] == ("joint" if joint_wins else "observation_only")
    # the default mode: offline unless the shipped regressor's single-hypothesis tracker beats it on that data
    assert sel["default_mode"] == ("offline" if err["offline"] <= err[sel["shipped"]] else "single")
    assert sel["default_mode"] in sel["mode_verdict"]
    assert tiny_training.tracker.config.default_mode == sel["default_mode"]
    a = report["autoinit"]
    assert a["tracker"] == sel["shipped"] and a["mode"] == sel["default_mode"] and "+ 1 deg" in a["rule"]
    assert all(r["reference_error_deg"] >= 0 for r in a["starts"])
    trk = t["tracker"]
    assert trk["mode"] == sel["default_mode"] and trk["error_deg"] == a["auto_full_error_deg"]
    assert trk["over_best_peer"] == pytest.approx(trk["error_deg"] / a["best_peer_error_deg"], abs=1e-3)
    assert 0.0 <= a["success_rate"] <= a["success_rate_2deg"] <= 1.0  # within 1 deg implies within 2 deg
    assert a["best_peer"] in PEERS and a["best_peer_error_deg"] == min(t["error_deg"]["peers"].values())
    assert a["auto_full_heading_rms_deg"] >= 0
    text = summary_table(report)
    assert "peer mlp" in text and "joint / best peer" in text and "model selection: shipped" in text
    assert f"THE TRACKER (default mode {sel['default_mode']}" in text and "model selection: default mode" in text
