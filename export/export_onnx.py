"""Export a trained tracker to ONNX for the torch-free runtime (``torchsil.runtime.OnnxTracker``).

    python export/export_onnx.py --model runs/default/model.pt --out exports/default

Writes ``tracker_step.onnx``, ``observation.onnx``, ``descriptor.onnx`` and ``meta.json`` to --out (see
``torchsil/export.py``). A missing file or one that is not a torchsil model is reported on one line, exit status 2.
"""
from __future__ import annotations

import argparse
import logging
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

PROG = "export_onnx"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="model.pt written by train.py")
    p.add_argument("--out", type=Path, required=True, help="folder for the ONNX graphs and meta.json")
    p.add_argument("--example-batch", type=int, default=2, help="batch size traced (the graphs take any batch)")
    p.add_argument("--verbose", action="store_true", help="show the exporter's warnings")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from torchsil.deploy.onnx_export import export_onnx
    from torchsil.tracking.model_io import ModelFormatError

    if not args.verbose:
        logging.getLogger("torch.onnx").setLevel(logging.ERROR)  # e.g. "torchvision is not installed"
    try:
        with warnings.catch_warnings():
            if not args.verbose:
                warnings.simplefilter("ignore")
            paths = export_onnx(args.model, args.out, example_batch=args.example_batch)
    except (FileNotFoundError, ModelFormatError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    for name, path in paths.items():
        print(f"{name:>13}: {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
