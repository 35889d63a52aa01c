"""Every training stage run alone, on the results of the stages before it (the shared tiny config).

The chain (tests/training/conftest.py: ``chain``) repeats :func:`torchsil.training.pipeline.train`'s stage calls
one by one; with the same seeds it must reach the very numbers the pipeline reported (``tiny_training``), so the
stages are the pipeline.
"""
from __future__ import annotations

import time

import math

import pytest
import torch

from torchsil.tracking.tracker import Tracker
from torchsil.mocap.pose import angle_error
from torchsil.training import data as D, evaluation as E
from torchsil.training.domain_gap import domain_gap_report
from torchsil.training.hypothesis_stage import hypothesis_stage
from torchsil.runtime.stages import StageTimer
from torchsil.training.report import build_report


def test_data_stages(chain):
    cfg, data, renders, f = chain["config"], chain["data"], chain["renders"], chain["features"]
    assert len(data.train) == len(cfg.train)
    assert all(m.skeleton.joint_names == data.codec.skeleton.joint_names for m in data.train + [data.val, data.test])
    assert renders.views == [0.0, 180.0]
    assert renders.train.num_sequences == len(cfg.train) * cfg.views
    assert renders.train.points.shape[1] == cfg.n_points
    N, m, k = len(renders.train), data.codec.dim, cfg.codebook_k
    assert f.x_train.shape == (N, m) and f.z_train.shape == (N, k) and f.z_train.dtype == torch.float32
    assert f.z_val.shape == (len(renders.val), k) and f.z_test.shape == (len(renders.test), k)
    assert sum(len(x) for x in f.xs_train) == N and [len(x) for x in f.xs_train] == [len(z) for z in f.zs_train]
    torch.testing.assert_close(torch.cat(f.xs_train), f.x_train)
    assert f.descriptor is chain["descriptor"].descriptor and f.info is chain["descriptor"].info
    with pytest.raises(TypeError, match="'config'"):
        D.load_data({"train": ["humanoid3d_walk"]})


def test_describe_is_batch_independent(chain):
    f, renders = chain["features"], chain["renders"]
    z = D.describe(f.descriptor, renders.val, batch=7)  # many small batches against the stage's 512
    torch.testing.assert_close(z, f.z_val)


def test_evaluation(chain):
    ev, f, auto, cfg = chain["evaluation"], chain["features"], chain["autoinit"], chain["config"]
    T = len(f.x_test)
    assert all(v.shape == f.x_test.shape for v in ev.estimates.values())
    torch.testing.assert_close(ev.estimates["dynamics_only"][:2], f.x_test[:2])
    assert ev.joint.x.shape == f.x_test.shape and ev.val_joint.x.shape == f.x_val.shape
    assert [r["start_frame"] for r in auto.starts] == list(range(0, T - 1, cfg.autoinit_stride))
    assert auto.success_rate == sum(r["success"] for r in auto.starts) / len(auto.starts)
    assert set(ev.peer_estimates) == {"knn", "knn_median", "ridge", "mlp"}
    for k, v in ev.peer_estimates.items():
        assert ev.error_deg["peers"][k] == pytest.approx(angle_error(v, f.x_test), abs=1e-3)
        assert ev.heading_rms_deg["peers"][k] == pytest.approx(E.heading_rms(v, f.x_test), abs=1e-3)
    assert all(r["success_2deg"] for r in auto.starts if r["success"])  # within 1 deg is within 2 deg
    assert auto.success_rate_2deg == sum(r["success_2deg"] for r in auto.starts) / len(auto.starts)
    with pytest.raises(TypeError, match="'tracker'"):
        E.evaluate("tracker", f)


def test_damping_sweep_alone(chain):
    rows = E.sweep_damping(chain["problem"].with_activity_floor(chain["refits"].activity_floor),
                           chain["search"].params, values=(0.0, 1.0), progress=False)
    assert [r["s"] for r in rows] == [0.0, 1.0]
    assert all(math.isfinite(r["test_error_deg"]) and r["n_relevance"] >= 0 for r in rows), rows


def test_stages_reproduce_the_pipeline(chain, tiny_training):
    """The stage chain with train()'s seeds gives train()'s report, figure for figure."""
    c = chain
    report = build_report(c["config"], data=c["data"], renders=c["renders"], features=c["features"],
                          dynamics=c["dynamics"], widths=c["widths"], observation=c["observation"],
                          search=c["search"], refits=c["refits"], tracker=c["tracker"], evaluation=c["evaluation"],
                          autoinit=c["autoinit"], damping_sweep=[], peers=c["peers"], selection=c["selection"])
    report["domain_gap"] = domain_gap_report(c["config"], c["tracker"], c["features"])
    ref = dict(tiny_training.report)
    # added by train() after build_report
    ref["test"] = {k: v for k, v in ref["test"].items() if k not in ("reprojection_iou", "tracking_modes")}
    assert list(report) == [k for k in ref if k not in ("timings_s", "hypotheses")]
    for key in ("test", "val", "n_relevance", "n_candidates", "hyperparameters", "cross_validation",
                "closed_loop_rounds", "autoinit", "observation_only", "data", "selection", "peers", "domain_gap"):
        assert report[key] == ref[key], key
    assert isinstance(c["tracker"], Tracker)


def test_stage_timer():
    names = []
    timer = StageTimer(announce=names.append)
    with timer.stage("a"):
        pass
    with pytest.raises(RuntimeError):
        with timer.stage("b"):
            raise RuntimeError
    assert list(timer.times) == ["a", "b"] and timer.total() >= timer.times["a"] and names == ["a", "b"]
    with timer.stage("a"):  # a stage entered again adds to its time
        time.sleep(0.01)
    assert timer.times["a"] >= 0.01 and str(timer).startswith("a 0.0 s, b 0.0 s")


def test_rendered_mirrors_are_the_training_rows_mirrored(chain):
    """mirror_features: row n is training row n through mirror_map, rendered (its own silhouette, not a copy of
    the original's), and the hypothesis model then holds both and offers no copied mirror."""
    import numpy as np

    from torchsil.mocap.mirror import mirror_map
    from torchsil.runtime.hypotheses import apply_mirror
    from torchsil.runtime.sequence import nearest_count

    mir, f, cfg = chain["rendered_mirrors"], chain["features"], chain["config"]
    assert mir.z.shape == f.z_train.shape and mir.x.shape == f.x_train.shape
    perm, sign = mirror_map(chain["data"].codec)
    np.testing.assert_allclose(mir.x.numpy(), apply_mirror(f.x_train.numpy(), perm, sign), atol=1e-3)
    both = ~chain["renders"].train.empty & ~mir.empty
    gap = (mir.z[both] - f.z_train[both]).norm(dim=1)
    assert float(gap.median()) > 1e-3  # a mirror's render differs from the original's (perspective, occlusion)
    model = hypothesis_stage(cfg, f, chain["renders"].train.empty, chain["data"].codec, chain["dynamics"],
                             mirrors=mir).model
    assert not bool(model.mirror_candidates) and model.num_examples == 2 * int(both.sum())
    assert bool(chain["hypothesis_model"].mirror_candidates) == (not cfg.mirror_examples)
    tables = model.tables(chain["dynamics"].dynamics)
    assert nearest_count(tables, 5) == 10
    X, Z = tables.candidates(np.array([0, 3]))
    assert X.shape[0] == Z.shape[0] == 2
    back = type(tables).from_arrays({k: v for k, v in tables.arrays().items() if k != "mirror_candidates"})
    assert back.mirror_candidates  # files from before the flag: copied mirrors
