"""Train and evaluate a torchsil tracker.

    python train.py                                   # the embedded DeepMimic clips (pybullet_data), < 10 min on 2 cores
    python train.py --train A.bvh B.bvh --val V.bvh --test T.bvh --out runs/mine
    python train.py --sweep-damping                   # also the paper's fig. 3 (test error against s)

Writes model.pt (load it with ``torchsil.load_model``), report.json and plots to --out, and prints a summary.
"""
from __future__ import annotations

import argparse
import sys

from torchsil.training.pipeline import DEFAULT_TEST, DEFAULT_TRAIN, DEFAULT_VAL, TrainConfig, summary_table, train


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    d = TrainConfig()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--train", nargs="+", default=list(DEFAULT_TRAIN),
                   help="training motions: .bvh or DeepMimic .txt paths or clip names; ':xN' repeats a looping clip")
    p.add_argument("--val", default=DEFAULT_VAL, help="validation motion (choose hyperparameters on it; make it turn)")
    p.add_argument("--test", default=DEFAULT_TEST, help="test motion (reported only)")
    p.add_argument("--out", default=d.out, help="output folder (default %(default)s)")
    p.add_argument("--fps", type=float, default=d.fps, help="resample every motion to this rate (default %(default)s)")
    p.add_argument("--views", type=int, default=d.views, help="camera azimuths rendered per training frame")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--device", default=d.device, help="torch device, e.g. cpu or cuda")
    p.add_argument("--n-points", type=int, default=d.n_points, help="outline points per silhouette")
    p.add_argument("--codebook-k", type=int, default=d.codebook_k, help="shape-context centres")
    p.add_argument("--nus", type=float, nargs="+", default=list(d.nus), help="bridge sparsity weights to try")
    p.add_argument("--heading-weights", type=float, nargs="+", default=list(d.heading_weights),
                   help="extra x-kernel weights on the heading pair to try")
    p.add_argument("--obs-beta-z-scales", type=float, nargs="+", default=list(d.obs_beta_z_scales))
    p.add_argument("--obs-nus", type=float, nargs="+", default=list(d.obs_nus),
                   help="bridge sparsity weights to try for the observation-only RVM")
    p.add_argument("--beta-x-scales", type=float, nargs="+", default=list(d.beta_x_scales))
    p.add_argument("--beta-z-scales", type=float, nargs="+", default=list(d.beta_z_scales))
    p.add_argument("--dampings", nargs="+", default=[str(s) for s in d.dampings],
                   help="C choices: 'learned' or s in [0, 1] (C = s*I)")
    p.add_argument("--n-jitter", type=int, default=d.n_jitter, help="jittered x_hat samples per training state")
    p.add_argument("--closed-loop-rounds", type=int, default=d.closed_loop_rounds)
    p.add_argument("--max-centres", type=int, default=d.max_centres, help="basis functions offered to the bridge")
    p.add_argument("--sweep-damping", action="store_true", help="sweep s on the test set (paper fig. 3)")
    a = p.parse_args(argv)
    dampings: list[str | float] = []
    for s in a.dampings:
        try:
            dampings.append(s if s == "learned" else float(s))
        except ValueError:
            p.error(f"--dampings: expected 'learned' or a number in [0, 1], got {s!r}")
    return TrainConfig(train=a.train, val=a.val, test=a.test, out=a.out, fps=a.fps, views=a.views, seed=a.seed,
                       device=a.device, n_points=a.n_points, codebook_k=a.codebook_k, nus=a.nus,
                       beta_x_scales=a.beta_x_scales, beta_z_scales=a.beta_z_scales, dampings=dampings,
                       heading_weights=a.heading_weights, obs_beta_z_scales=a.obs_beta_z_scales, obs_nus=a.obs_nus,
                       n_jitter=a.n_jitter, closed_loop_rounds=a.closed_loop_rounds, max_centres=a.max_centres,
                       sweep_damping=a.sweep_damping)


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    try:
        _, report = train(cfg)
    except (ValueError, FileNotFoundError, TypeError) as e:
        print(f"train.py: error: {e}", file=sys.stderr)
        return 2
    print()
    print(summary_table(report))
    print(f"\nwrote {cfg.out}/model.pt, report.json and plots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
