"""train() end to end on the shared tiny config (tests/conftest.py: ``tiny_training``): outputs and report."""
from __future__ import annotations

import json

import pytest

from torchsil.tracking.model_io import load_model
from torchsil.tracking.tracker import Tracker
from torchsil.training.pipeline import TrainConfig, summary_table, train

REPORT_KEYS = ["torchsil_version", "config", "data", "test", "val", "n_relevance", "n_candidates", "observation_only",
               "autoinit", "hyperparameters", "dynamics", "cross_validation", "closed_loop_rounds", "descriptor",
               "damping_sweep", "machine", "domain_gap", "timings_s"]
STAGES = ["load motions", "render silhouettes", "fit descriptor", "describe silhouettes", "fit dynamics",
          "fit observation-only RVM", "fit joint regressor (cross-validation)", "closed-loop refits", "evaluate",
          "automatic initialisation", "domain gap", "save", "total"]


def test_report_keys_and_files(tiny_training):
    report, out = tiny_training.report, tiny_training.out
    assert list(report) == REPORT_KEYS
    assert list(report["timings_s"]) == STAGES  # no damping sweep: sweep_damping is off
    assert all(v >= 0 for v in report["timings_s"].values())
    assert json.loads((out / "report.json").read_text()) == json.loads(json.dumps(report))
    for name in ("model.pt", "fig5_tracks.png", "fig2_activity.png", "strip.png"):
        assert (out / name).is_file(), name
    assert list(report["test"]["error_deg"]) == ["joint", "dynamics_only", "observation_only", "mean_pose"]
    assert set(report["hyperparameters"]) >= {"beta_x", "beta_z", "beta_x0", "beta_z0", "beta_x_scale",
                                              "heading_weight", "beta_z_scale", "nu", "C", "dynamics_lam",
                                              "activity_floor"}
    assert [r["round"] for r in report["closed_loop_rounds"]] == [0, 1]
    rows = report["cross_validation"]
    assert [r["model"] for r in rows] == ["observation_only", "joint"]  # 1-value grids: one trial each
    assert report["config"]["train"] == list(tiny_training.config.train)
    assert 0.0 <= report["autoinit"]["success_rate"] <= 1.0 and report["autoinit"]["starts"]
    assert "relevance vectors" in summary_table(report)


def test_joint_tracker_beats_dynamics_only(tiny_training):
    e = tiny_training.report["test"]["error_deg"]
    assert e["joint"] < e["dynamics_only"], e


def test_model_round_trips(tiny_training):
    tracker = load_model(tiny_training.out / "model.pt")
    assert isinstance(tracker, Tracker) and isinstance(tiny_training.tracker, Tracker)
    assert tracker.config == tiny_training.tracker.config
    assert tracker.config.activity_floor == tiny_training.report["hyperparameters"]["activity_floor"] >= 0
    assert tracker.regressor.num_relevance == tiny_training.report["n_relevance"]


def test_train_checks_its_config(tmp_path):
    with pytest.raises(TypeError, match="'config'"):
        train({"views": 2})
    with pytest.raises(ValueError, match="'views'"):
        train(TrainConfig(views=0, out=str(tmp_path)))
    assert not any(tmp_path.iterdir())  # nothing written before the config is checked
