"""Train and evaluate a torchsil tracker: ``python train.py [flags]`` is ``torchsil train [flags]``.

    python train.py                                   # the embedded DeepMimic clips (pybullet_data), < 10 min on 2 cores
    python train.py --train A.bvh B.bvh --val V.bvh --test T.bvh --out runs/mine
    python train.py --sweep-damping                   # also the paper's fig. 3 (test error against s)

Writes model.pt (load it with ``torchsil.load_model``), report.json and plots to --out, and prints a summary.
See :mod:`torchsil.cli.train` for the flags.
"""
from __future__ import annotations

import sys

from torchsil.cli import main as torchsil_main


def main(argv: list[str] | None = None) -> int:
    return torchsil_main(["train", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
