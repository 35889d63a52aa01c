"""TrainConfig on the command line: the flags of ``torchsil train`` and the config they make.

    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    cfg = config_from_args(parser.parse_args(["--views", "4"]))   # a TrainConfig

Example:
    >>> import argparse
    >>> p = argparse.ArgumentParser()
    >>> add_config_arguments(p)
    >>> config_from_args(p.parse_args(["--views", "4", "--dampings", "learned", "0.5"])).dampings
    ['learned', 0.5]
"""
from __future__ import annotations

import argparse

from torchsil.training.pipeline import DEFAULT_TEST, DEFAULT_TRAIN, DEFAULT_VAL, TrainConfig

__all__ = ["add_config_arguments", "config_from_args"]


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one flag per user-facing :class:`~torchsil.training.pipeline.TrainConfig` field, defaults from it."""
    d = TrainConfig()
    p = parser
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


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`~torchsil.training.pipeline.TrainConfig` of parsed flags.

    Raises:
        ValueError: a ``--dampings`` entry that is neither 'learned' nor a number.
    """
    a = args
    dampings: list[str | float] = []
    for s in a.dampings:
        try:
            dampings.append(s if s == "learned" else float(s))
        except ValueError:
            raise ValueError(f"--dampings: expected 'learned' or a number in [0, 1], got {s!r}") from None
    return TrainConfig(train=a.train, val=a.val, test=a.test, out=a.out, fps=a.fps, views=a.views, seed=a.seed,
                       device=a.device, n_points=a.n_points, codebook_k=a.codebook_k, nus=a.nus,
                       beta_x_scales=a.beta_x_scales, beta_z_scales=a.beta_z_scales, dampings=dampings,
                       heading_weights=a.heading_weights, obs_beta_z_scales=a.obs_beta_z_scales, obs_nus=a.obs_nus,
                       n_jitter=a.n_jitter, closed_loop_rounds=a.closed_loop_rounds, max_centres=a.max_centres,
                       sweep_damping=a.sweep_damping)
