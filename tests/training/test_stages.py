"""Every training stage run alone, on the results of the stages before it (the shared tiny config).

The chain (tests/training/conftest.py: ``chain``) repeats :func:`torchsil.training.pipeline.train`'s stage calls
one by one; with the same seeds it must reach the very numbers the pipeline reported (``tiny_training``), so the
stages are the pipeline.
"""
from __future__ import annotations

import math

import pytest
import torch

from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.tracking.tracker import Tracker
from torchsil.mocap.pose import angle_error
from torchsil.training import data as D, evaluation as E, selection as S
from torchsil.training.domain_gap import domain_gap_report
from torchsil.training.report import StageTimer, build_report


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


def test_dynamics_and_widths(chain):
    dyn, f = chain["dynamics"], chain["features"]
    assert dyn.info["lam"] in [row["lam"] for row in dyn.info["table"]]  # λ chosen from the grid tried
    assert math.isfinite(dyn.info["spectral_radius"])
    beta_x0, beta_z0 = chain["widths"]
    assert beta_x0 > 0 and beta_z0 > 0 and math.isfinite(beta_x0) and math.isfinite(beta_z0)
    # β_x0 is the inverse mean one-step squared error: check against a loop over frames
    errs = [float((dyn.dynamics(x[t - 1: t], x[t - 2: t - 1]) - x[t: t + 1]).pow(2).sum())
            for x in f.xs_train for t in range(2, len(x))]
    assert beta_x0 == pytest.approx(1.0 / (sum(errs) / len(errs)), rel=1e-4)


def test_observation_model(chain):
    obs, cfg = chain["observation"], chain["config"]
    assert isinstance(obs.regressor, SparseKernelRegressor) and obs.regressor.num_relevance >= 1
    assert cfg.obs_linear_z == "choose"  # both forms are fitted, and the chosen one is the regressor's
    assert len(obs.cv_rows) == 2 * len(cfg.obs_beta_z_scales) * len(cfg.obs_nus)
    assert obs.info["n_relevance"] == obs.regressor.num_relevance and "n_candidates" in obs.info
    assert obs.regressor.uses_linear_z == obs.info["linear_z"]


def test_joint_search_and_refits(chain):
    cfg, problem, search, refits = chain["config"], chain["problem"], chain["search"], chain["refits_run"]
    assert search.params == {"beta_x_scale": cfg.beta_x_scales[0], "heading_weight": cfg.heading_weights[0],
                             "beta_z_scale": cfg.beta_z_scales[0], "nu": cfg.nus[0], "C": cfg.dampings[0]}
    assert len(search.cv_rows) == 1  # one value per grid: every sweep revisits the same setting
    assert search.val_error == pytest.approx(problem.validate(search.regressor))
    n = len(refits.rows) - 1  # rounds run: up to the first refit that is not kept
    assert 1 <= n <= cfg.closed_loop_rounds and [r["round"] for r in refits.rows] == list(range(n + 1))
    assert all(r["kept"] for r in refits.rows[:-1]) and (n == cfg.closed_loop_rounds or not refits.rows[-1]["kept"])
    assert refits.val_error <= search.val_error  # a refit is kept only when it validates better
    assert refits.val_error == pytest.approx(min(r["val_error_deg"] for r in refits.rows), abs=1e-4)
    assert refits.activity_floor >= 0 and math.isfinite(refits.activity_floor)
    bx = problem.beta_x(search.params)
    assert bx.shape == (chain["data"].codec.dim,)
    torch.testing.assert_close(bx[:2], bx[2:3].expand(2) * search.params["heading_weight"])
    assert problem.make_tracker(search.regressor).config.activity_floor == 1e-6  # floor only after the refits
    assert chain["joint_tracker"].config.activity_floor == chain["refits"].activity_floor


def test_refits_skipped(chain):
    """With ``skip`` no round runs: the search's regressor, a row that says why, the floor measured on it."""
    problem, search = chain["problem"], chain["search"]
    skipped = S.refit_closed_loop(problem, search, skip="the selection ships observation_only")
    assert skipped.regressor is search.regressor and skipped.val_error == search.val_error
    assert skipped.rows[1] == {"round": 1, "skipped": "the selection ships observation_only"}
    act = problem.make_tracker(search.regressor).track_observations(
        chain["features"].z_val, init=chain["features"].x_val[:2], reinit=False).total_activity
    assert skipped.activity_floor == pytest.approx(float(torch.quantile(act.double(), 0.01)) * 1e-3)
    with pytest.raises(TypeError, match="skip"):
        S.refit_closed_loop(problem, search, skip=3)
    # the search scores fits on the selection split; the chosen setting is refitted on everything
    err, errs = problem.selection_error(search.cv_regressor)
    assert err == pytest.approx(search.selection_error) and errs == pytest.approx(search.window_errors)
    assert search.cv_rows[0]["selection_error_deg"] == pytest.approx(search.selection_error, abs=1e-4)
    assert problem.cv_pairs[0].shape[0] < problem.base_pairs[0].shape[0]


def test_sparsest_within_prefers_the_largest_key_within_tolerance():
    trials = [(10.0, 1, "a"), (10.4, 3, "b"), (10.6, 5, "c"), (math.inf, 9, "d")]
    assert S.sparsest_within(trials, 0.05)[2] == "b"
    assert S.sparsest_within(trials, 0.0)[2] == "a"
    assert S.sparsest_within(trials, 1.0)[2] == "c"
    with pytest.raises(FloatingPointError):
        S.sparsest_within([(math.inf, 1, "x")], 0.05)


def _form_trials(errors_kept: list[tuple[float, float, int]], tag: str) -> list[tuple]:
    return [(e, nu, f"{tag}@{nu:g}", {"n_relevance": k}) for e, nu, k in errors_kept]


def test_sparsest_over_forms_against_a_brute_force_reading():
    """The two-stage rule against its statement, checked by brute force on random curves; and the two cases it
    is for: the default data's curves (the linear form's pick is sparser and validates within 5 % of the other
    pick: it wins) and a small set validated on another motion (the linear form validates 13 % worse: it loses)."""
    default = {False: _form_trials([(6.63, 3e2, 1000), (6.77, 1e4, 535), (6.95, 2e4, 343), (7.09, 3e4, 227)], "k"),
               True: _form_trials([(6.64, 3e2, 1000), (6.80, 2e4, 283), (6.97, 2.5e4, 231), (7.06, 3e4, 192)], "kl")}
    assert S.sparsest_over_forms(default, 0.05)[2] == "kl@25000"
    small = {False: _form_trials([(12.36, 3e3, 120)], "k"), True: _form_trials([(13.97, 3e3, 95)], "kl")}
    assert S.sparsest_over_forms(small, 0.05)[2] == "k@3000"
    g = torch.Generator().manual_seed(0)
    for _ in range(200):
        forms = {}
        for tag in ("a", "b", "c")[: int(torch.randint(1, 4, (1,), generator=g))]:
            n = int(torch.randint(1, 6, (1,), generator=g))
            errs = (5 + torch.rand(n, generator=g)).tolist()
            kept = torch.randint(1, 1000, (n,), generator=g).tolist()
            forms[tag] = _form_trials([(e, float(i), k) for i, (e, k) in enumerate(zip(errs, kept))], tag)
        picks = []
        for t in forms.values():  # stage 1, as stated: the largest ν within 5 % of the form's best
            best = min(e for e, *_ in t)
            picks.append(max((x for x in t if x[0] <= 1.05 * best), key=lambda x: x[1]))
        best = min(p[0] for p in picks)  # stage 2: the fewest vectors within 5 % of the best pick
        fewest = min(p[3]["n_relevance"] for p in picks if p[0] <= 1.05 * best)
        got = S.sparsest_over_forms(forms, 0.05)
        assert got in picks and got[0] <= 1.05 * best and got[3]["n_relevance"] == fewest
    with pytest.raises(FloatingPointError):
        S.sparsest_over_forms({False: _form_trials([(math.inf, 1.0, 3)], "k")}, 0.05)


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
    report["domain_gap"] = domain_gap_report(c["config"], c["tracker"], c["features"], c["data"].codec,
                                             c["renders"].camera)
    ref = dict(tiny_training.report)
    # added by train() after build_report
    ref["test"] = {k: v for k, v in ref["test"].items() if k not in ("reprojection_iou", "tracking_modes")}
    assert list(report) == [k for k in ref if k not in ("timings_s", "hypotheses")]
    for key in ("test", "val", "n_relevance", "n_candidates", "hyperparameters", "cross_validation",
                "closed_loop_rounds", "autoinit", "observation_only", "data", "selection", "peers", "domain_gap"):
        assert report[key] == ref[key], key
    assert isinstance(c["tracker"], Tracker)


def test_stage_timer():
    timer = StageTimer(announce=False)
    with timer.stage("a"):
        pass
    with pytest.raises(RuntimeError):
        with timer.stage("b"):
            raise RuntimeError
    assert list(timer.times) == ["a", "b"] and timer.total() >= timer.times["a"]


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
    model, _ = S.hypothesis_stage(cfg, f, chain["renders"].train.empty, chain["data"].codec, chain["dynamics"],
                                  mirrors=mir)
    assert not bool(model.mirror_candidates) and model.num_examples == 2 * int(both.sum())
    assert bool(chain["hypothesis_model"].mirror_candidates) == (not cfg.mirror_examples)
    tables = model.tables(chain["dynamics"].dynamics)
    assert nearest_count(tables, 5) == 10
    X, Z = tables.candidates(np.array([0, 3]))
    assert X.shape[0] == Z.shape[0] == 2
    back = type(tables).from_arrays({k: v for k, v in tables.arrays().items() if k != "mirror_candidates"})
    assert back.mirror_candidates  # files from before the flag: copied mirrors
