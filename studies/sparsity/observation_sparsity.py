"""The observation-only RVM's sparsity / error curve, with and without the linear observation term L z.

    OMP_NUM_THREADS=1 python studies/sparsity/observation_sparsity.py                  # default data
    OMP_NUM_THREADS=1 python studies/sparsity/observation_sparsity.py --features /tmp/f.pt --plot c.png

The data stages of ``train()`` (motions, renders, descriptor, dynamics) run once (``--features`` caches the
:class:`~torchsil.training.data.Features` and β_z0 with ``torch.save``); then for every ν of ``--nus`` the
observation-only RVM is fitted on all training frames as ``fit_observation_model`` fits it (same candidates, one
kernel design shared by the grid), at the β_z scale ``--beta-z-scale``, once with the linear term and once
without. Each row gives the relevance vectors kept of those offered, the validation error (what the training's
selection rule reads: the sparsest ν within ``sparsity_tolerance`` of the best) and the test error of the
observation-only estimate (``report.json`` ``test.error_deg.observation_only``), both eq. 5 in degrees.

Prints a markdown table and, for each form, the setting the training's rule would take from this grid; writes
``--json``; ``--plot`` draws the kept fraction against both errors.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm


def data_stages(cfg):
    """The data stages of ``train()`` (same calls, same order, same seed): the motions, the features, the dynamics
    fit and the kernel width scales (β_x0, β_z0). ``sparsity_curve.py`` builds on them too."""
    from torchsil.training import data as D
    from torchsil.training.dynamics_fit import fit_dynamics_stage, reference_widths

    torch.manual_seed(cfg.seed)
    data = D.load_data(cfg, progress=False)
    renders = D.render_sets(cfg, data, progress=False)
    desc = D.fit_training_descriptor(cfg, renders, progress=False)
    feat = D.describe_silhouettes(cfg, renders, desc)
    dyn = fit_dynamics_stage(cfg, feat)
    widths = reference_widths(feat.xs_train, feat.z_train, dyn.dynamics, seed=cfg.seed)
    return data, feat, dyn, widths


def build_features(cfg):
    """The features and β_z0 of :func:`data_stages`: what the observation-only RVM is fitted on."""
    _, feat, _, widths = data_stages(cfg)
    return feat, widths[1]


def curve(cfg, feat, beta_z0: float, beta_z_scale: float, nus, progress: bool = True) -> list[dict]:
    """Every (linear term, ν): kept, validation and test error of the observation-only RVM on all training frames."""
    from torchsil.learning.regressor_fit import fit_regressor, kernel_design
    from torchsil.mocap.pose import angle_error

    x, z = feat.x_train, feat.z_train
    no_x_hat = x.new_zeros(x.shape)
    design = kernel_design(no_x_hat, z, x, beta_x=0.0, beta_z=beta_z0 * beta_z_scale, observation_only=True,
                           centres=cfg.max_centres, seed=cfg.seed)
    rows = []
    grid = [(lin, nu) for lin in (False, True) for nu in nus]
    for lin, nu in tqdm(grid, desc="obs-only fits", disable=not progress):
        t0 = time.perf_counter()
        reg, info = fit_regressor(no_x_hat, z, x, beta_x=0.0, beta_z=beta_z0 * beta_z_scale, nu=float(nu), C=0.0,
                                  observation_only=True, centres=cfg.max_centres, seed=cfg.seed,
                                  normalise=cfg.normalised_kernels, linear_z=lin, design=design)
        with torch.no_grad():
            val = angle_error(reg(feat.x_val.new_zeros(feat.x_val.shape), feat.z_val)[0], feat.x_val)
            test = angle_error(reg(feat.x_test.new_zeros(feat.x_test.shape), feat.z_test)[0], feat.x_test)
        rows.append({"linear_z": lin, "nu": float(nu), "kept": reg.num_relevance, "offered": info["n_candidates"],
                     "val_error_deg": round(val, 3), "test_error_deg": round(test, 3),
                     "fit_s": round(time.perf_counter() - t0, 1)})
    return rows


def rule_choice(rows: list[dict], tolerance: float) -> dict:
    """The row the training's rule takes: the largest ν within ``tolerance`` of the best validation error."""
    from torchsil.training.sparsity import sparsest_within

    trials = [(r["val_error_deg"], r["nu"], r) for r in rows]
    return sparsest_within(trials, tolerance)[2]


def main(argv=None) -> int:
    from torchsil.training.config import TrainConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nus", type=float, nargs="+", default=list(TrainConfig().obs_nus))
    ap.add_argument("--beta-z-scale", type=float, default=3.0, help="β_z = this × β_z0 (the default run's choice)")
    ap.add_argument("--features", type=Path, help="cache of the data stages (read when present, else written)")
    ap.add_argument("--json", type=Path, help="write the rows here")
    ap.add_argument("--plot", type=Path, help="draw the curve here (PNG)")
    args = ap.parse_args(argv)
    cfg = TrainConfig()
    if args.features is not None and args.features.exists():
        cached = torch.load(args.features, weights_only=False)
        feat, beta_z0 = cached["features"], cached["beta_z0"]
    else:
        t0 = time.perf_counter()
        feat, beta_z0 = build_features(cfg)
        print(f"data stages: {time.perf_counter() - t0:.0f} s")
        if args.features is not None:
            torch.save({"features": feat, "beta_z0": beta_z0}, args.features)
    rows = curve(cfg, feat, beta_z0, args.beta_z_scale, args.nus)
    print(f"\nobservation-only RVM, β_z = {args.beta_z_scale:g} β_z0, {rows[0]['offered']} candidates offered\n")
    print("| linear term | ν | kept | kept % | validation (°) | test (°) |\n|---|---|---|---|---|---|")
    for r in rows:
        form = "yes" if r["linear_z"] else "no"
        print(f"| {form} | {r['nu']:g} | {r['kept']} | {100 * r['kept'] / r['offered']:.1f} "
              f"| {r['val_error_deg']:.2f} | {r['test_error_deg']:.2f} |")
    print()
    for lin in (False, True):
        part = [r for r in rows if r["linear_z"] == lin]
        c = rule_choice(part, cfg.sparsity_tolerance)
        best = min(r["val_error_deg"] for r in part)
        print(f"{'with' if lin else 'without'} the linear term, the rule (largest ν within "
              f"{100 * cfg.sparsity_tolerance:g} % of the best validation {best:.2f}°) takes ν = {c['nu']:g}: "
              f"{c['kept']} of {c['offered']} kept ({100 * c['kept'] / c['offered']:.1f} %), validation "
              f"{c['val_error_deg']:.2f}°, test {c['test_error_deg']:.2f}°")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    if args.plot is not None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for lin, colour in ((False, "tab:blue"), (True, "tab:orange")):
            part = [r for r in rows if r["linear_z"] == lin]
            frac = [100 * r["kept"] / r["offered"] for r in part]
            label = "kernels + L z" if lin else "kernels only"
            ax.plot(frac, [r["val_error_deg"] for r in part], "o-", color=colour, label=f"{label}: validation")
            ax.plot(frac, [r["test_error_deg"] for r in part], "s--", color=colour, label=f"{label}: test")
        ax.axvline(25, color="grey", lw=0.8, ls=":")
        ax.set_xlabel("relevance vectors kept (% of offered)")
        ax.set_ylabel("observation-only error (°, eq. 5)")
        ax.set_title("observation-only RVM: sparsity against error")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
