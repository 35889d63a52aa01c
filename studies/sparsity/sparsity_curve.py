"""The joint regressor's sparsity / error curve: kept basis functions against selection, validation and test error.

    OMP_NUM_THREADS=1 python studies/sparsity/sparsity_curve.py                     # default data, 8 views
    OMP_NUM_THREADS=1 python studies/sparsity/sparsity_curve.py --views 4 --nus 3e4 1e5 3e5
    OMP_NUM_THREADS=1 python studies/sparsity/sparsity_curve.py --problem /tmp/p.pt    # cache the data stages

The data stages of ``train()`` (motions, renders, descriptor, dynamics, observation-only RVM) run once (``--problem``
caches the resulting :class:`~torchsil.training.joint_problem.JointProblem` with ``torch.save``); then for every ν of
``--nus``, at fixed kernel widths, heading weight and C (``--beta-x-scale`` ... ``--damping``; the defaults are the
default run's chosen setting), the joint regressor is fitted

* on the selection split (training less the held-out frames): its **selection error** (mean of the validation
  windows' and the held-out windows' mean eq.-5 error) and its two parts, as ``search_joint`` scores a trial;
* on all training frames: the **test error** of the single-hypothesis joint tracker started from the true first two
  poses and re-initialising when lost (``report.json`` ``test.error_deg.joint``), its heading RMS, and the
  **online** multiple-hypothesis mode from an automatic start (``test.tracking_modes.online``; the hypothesis model
  is built from every training row). The offline mode does not use the regressor and is not in the table.

Prints a markdown table and writes ``--json``; ``--plot`` draws kept fraction against the errors.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import torch
from tqdm.auto import tqdm


def build_problem(cfg):
    """The data stages of ``train()`` up to the joint problem (same calls, same order, same seed)."""
    from observation_sparsity import data_stages  # this study's other script (its folder is first on sys.path)

    from torchsil.training.joint_problem import joint_problem
    from torchsil.training.observation_fit import fit_observation_model
    from torchsil.training.selection_data import selection_split

    data, feat, dyn, widths = data_stages(cfg)
    obs = fit_observation_model(cfg, feat, widths[1], progress=False)
    split = selection_split(cfg, feat)
    return joint_problem(cfg, feat, dyn, obs, data.codec, *widths, split)


def curve_row(problem, params: dict, hypothesis_model, hypotheses: int) -> dict:
    """One ν: fit on the selection split (selection error) and on everything (test errors)."""
    from torchsil.mocap.pose import angle_error
    from torchsil.training.evaluation import heading_rms

    f, windows = problem.features, problem.selection.windows
    t0 = time.perf_counter()
    reg_cv, info_cv = problem.fit(params, None, cv=True)
    t_fit = time.perf_counter() - t0
    sel, errs = problem.selection_error(reg_cv)
    part = {g: [e for w, e in zip(windows, errs) if w.group == g] for g in ("val", "holdout")}
    reg, info = problem.fit(params, None)
    act = problem.make_tracker(reg).track_observations(f.z_val, init=f.x_val[:2], reinit=False).total_activity
    floor = float(torch.quantile(act.double(), 0.01)) * 1e-3
    tracker = problem.with_activity_floor(floor).make_tracker(reg)
    joint = tracker.track_observations(f.z_test, init=f.x_test[:2], reinit=True)
    tracker.hypothesis_model = hypothesis_model
    online = tracker.track_observations(f.z_test, init="auto", mode="online", hypotheses=hypotheses)
    n = info["n_candidates"]
    return {"nu": params["nu"], "n_relevance": reg.num_relevance, "n_candidates": n,
            "kept_fraction": round(reg.num_relevance / n, 4), "n_relevance_split": reg_cv.num_relevance,
            "selection_error_deg": round(sel, 3),
            "val_windows_error_deg": round(sum(part["val"]) / max(len(part["val"]), 1), 3),
            "holdout_error_deg": round(sum(part["holdout"]) / max(len(part["holdout"]), 1), 3),
            "test_joint_error_deg": round(angle_error(joint.x, f.x_test), 3),
            "test_joint_heading_rms_deg": round(heading_rms(joint.x, f.x_test), 3),
            "test_online_error_deg": round(angle_error(online.x, f.x_test), 3),
            "test_online_heading_rms_deg": round(heading_rms(online.x, f.x_test), 3),
            "fit_split_s": round(t_fit, 1), "rounds": info.get("rounds")}


def main(argv: list[str] | None = None) -> int:
    from torchsil.training.config import TrainConfig

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--views", type=int, default=8, help="TrainConfig.views")
    p.add_argument("--problem", type=Path, help="cache of the data stages (read if it exists, else written)")
    p.add_argument("--nus", type=float, nargs="+", default=[1e4, 3e4, 6e4, 1e5, 1.5e5, 2e5, 3e5, 5e5])
    p.add_argument("--beta-x-scale", type=float, default=0.1)
    p.add_argument("--heading-weight", type=float, default=30.0)
    p.add_argument("--beta-z-scale", type=float, default=30.0)
    p.add_argument("--damping", default="0.0", help="C: 'learned' or s in [0, 1]")
    p.add_argument("--json", type=Path, help="write the rows here")
    p.add_argument("--plot", type=Path, help="kept fraction against the errors (PNG)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")

    from torchsil.learning.hypothesis_model import fit_hypothesis_model

    if args.problem is not None and args.problem.is_file():
        problem = torch.load(args.problem, weights_only=False)
        problem = problem["problem"] if isinstance(problem, dict) else problem
    else:
        problem = build_problem(TrainConfig(views=args.views))
        if args.problem is not None:
            torch.save(problem, args.problem)
    f = problem.features
    hyp, _ = fit_hypothesis_model(f.z_train, f.x_train, f.z_val, f.x_val, problem.codec, problem.dynamics)
    C = args.damping if args.damping == "learned" else float(args.damping)
    base = {"beta_x_scale": args.beta_x_scale, "heading_weight": args.heading_weight,
            "beta_z_scale": args.beta_z_scale, "C": C}
    rows = [curve_row(problem, dict(base, nu=nu), hyp, problem.config.hypotheses)
            for nu in tqdm(args.nus, desc="sparsity curve")]
    print(f"\nsetting: {base}; {problem.config.views} views, {f.x_train.shape[0]} training frames\n")
    print("| ν | kept (of offered) | kept % | selection error (°) | validation windows | held-out | "
          "test, single-hypothesis joint (° / heading RMS) | test, online (° / heading RMS) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['nu']:.3g} | {r['n_relevance']} of {r['n_candidates']} | {100 * r['kept_fraction']:.1f} | "
              f"{r['selection_error_deg']:.2f} | {r['val_windows_error_deg']:.2f} | {r['holdout_error_deg']:.2f} | "
              f"{r['test_joint_error_deg']:.2f} / {r['test_joint_heading_rms_deg']:.1f} | "
              f"{r['test_online_error_deg']:.2f} / {r['test_online_heading_rms_deg']:.1f} |")
    if args.json:
        args.json.write_text(json.dumps({"setting": {k: str(v) for k, v in base.items()}, "rows": rows}, indent=1))
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        kf = [100 * r["kept_fraction"] for r in rows]
        for key, label in (("selection_error_deg", "selection (split fit)"),
                           ("val_windows_error_deg", "validation windows"), ("holdout_error_deg", "held-out stretches"),
                           ("test_joint_error_deg", "test, single hypothesis"),
                           ("test_online_error_deg", "test, online")):
            ax.plot(kf, [r[key] for r in rows], "o-", label=label)
        ax.axvline(25, color="grey", ls=":", lw=1)
        ax.set_xlabel("basis functions kept (% of offered)")
        ax.set_ylabel("error (°, eq. 5)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main())
