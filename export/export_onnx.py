"""Export a trained tracker to ONNX: ``python export/export_onnx.py [flags]`` is ``torchsil export [flags]``.

    python export/export_onnx.py --model runs/default/model.pt --out exports/default

Writes ``tracker_step.onnx``, ``observation.onnx``, ``descriptor.onnx`` and ``meta.json`` to --out, swapped in
whole (see :mod:`torchsil.cli.export`). A missing file or one that is not a torchsil model is reported on one
line, exit status 2.
"""
from __future__ import annotations

import sys

from torchsil.cli import main as torchsil_main


def main(argv: list[str] | None = None) -> int:
    return torchsil_main(["export", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
