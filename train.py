"""Train and evaluate a torchsil tracker.

    python train.py                                   # the embedded DeepMimic clips (pybullet_data), < 10 min on 2 cores
    python train.py --train A.bvh B.bvh --val V.bvh --test T.bvh --out runs/mine
    python train.py --sweep-damping                   # also the paper's fig. 3 (test error against s)
    python train.py --help                            # one flag per TrainConfig field

Writes model.pt (load it with ``torchsil.load_model``), report.json and plots to --out, and prints a summary.
"""
from __future__ import annotations

import argparse
import sys

from torchsil.training.config import add_config_arguments, config_from_args


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arguments(parser)
    cfg = config_from_args(parser.parse_args(argv))
    from torchsil.training.pipeline import summary_table, train  # after parsing: --help stays fast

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
