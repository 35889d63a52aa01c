"""``torchsil export``: a trained model to ONNX for the torch-free runtime (:class:`torchsil.runtime.OnnxTracker`).

    torchsil export --model runs/default/model.pt --out exports/default

Writes ``tracker_step.onnx``, ``observation.onnx``, ``descriptor.onnx`` and ``meta.json``
(:func:`torchsil.deploy.onnx_export.export_onnx`) into a temporary folder beside --out, reads it back (meta.json
parsed, every graph parsed by onnx) and swaps it in whole (:func:`torchsil.runtime.atomic.output_set`, journaled: a
kill between the two renames is rolled forward by the next run), so --out holds either the previous export or the
new one, never a mixture; --out is locked for the run (a second export onto it is refused, exit status 2) and a
full disk or a write error is one line with the previous export intact; a non-empty --out that is not an
export (no meta.json) is refused, since it would be replaced whole. meta.json carries the model's training framing
(``"framing"``, stored in model.pt at training) that ``torchsil track --onnx`` frames video silhouettes with.
"""
from __future__ import annotations

import argparse
import contextlib
import logging
import os
import warnings
from pathlib import Path

from torchsil.cli._common import CLIError, check_input_file, check_output_dir, load_checked_model, lock_outputs, say

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("export", help="export a model to ONNX graphs + meta.json (the torch-free runtime)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="model.pt written by torchsil train")
    p.add_argument("--out", type=Path, required=True, help="folder for the ONNX graphs and meta.json (replaced whole)")
    p.add_argument("--example-batch", type=int, default=2, help="batch size traced (the graphs take any batch)")
    p.add_argument("--verbose", action="store_true", help="show the exporter's warnings")
    p.add_argument("--quiet", action="store_true", help="no stage messages")
    return p


def run(args: argparse.Namespace) -> int:
    """Check, export into a temporary folder, swap the folder in; return the exit status."""
    from torchsil.runtime.atomic import OutputError, output_set

    if args.example_batch < 1:
        raise CLIError(f"--example-batch must be at least 1, got {args.example_batch}")
    out: Path = args.out
    check_output_dir(out, "--out")
    check_input_file(args.model, "--model", "model.pt file")
    model_real = os.path.realpath(args.model)
    if os.path.commonpath([model_real, os.path.realpath(out)]) == os.path.realpath(out):
        raise CLIError(f"--out would overwrite the input --model: '{args.model}' lies inside '{out}', which is "
                       f"replaced whole")
    if out.is_dir() and any(out.iterdir()) and not (out / "meta.json").is_file():
        raise CLIError(f"--out '{out}' is a folder that holds files but no meta.json (not a torchsil export); it "
                       f"would be replaced whole: name a new or an export folder")
    with contextlib.ExitStack() as held:
        lock_outputs({out: "--out"}, held, writable=[out])  # a second export onto --out is refused; a read-only --out fails here
        payload, tracker = load_checked_model(args.model)
        from torchsil.deploy.onnx_export import export_onnx

        if not args.verbose:
            logging.getLogger("torch.onnx").setLevel(logging.ERROR)  # e.g. "torchvision is not installed"
        say(args.quiet, f"exporting {args.model}")
        try:
            with output_set([], dirs=[out]) as outs:  # a folder swapped in whole (journaled)
                tmp = outs[out]
                with warnings.catch_warnings():
                    if not args.verbose:
                        warnings.simplefilter("ignore")
                    paths = export_onnx(tracker, tmp, train_config=payload.get("train_config") or {},
                                        example_batch=args.example_batch)
                with outs.writing(out):
                    _check_export(tmp)
                sizes = {name: p.stat().st_size for name, p in paths.items()}
        except OutputError as err:
            kept = "" if err.partial else "; the earlier export is unchanged"
            raise CLIError(f"cannot write --out '{out}': {err.reason}{kept}") from None
        except (OSError, RuntimeError) as err:  # a full disk inside the exporter (torch / onnx raise either)
            if isinstance(err, RuntimeError) and "write" not in str(err).lower():
                raise
            reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err).splitlines()[0][:200]
            raise CLIError(f"cannot write --out '{out}': {reason}; the earlier export is unchanged") from None
    for name, path in paths.items():
        print(f"{name:>13}: {out / path.name} ({sizes[name] / 1024:.0f} KiB)")
    return 0


def _check_export(folder: Path) -> None:
    """The export reads back: meta.json parses and every file it lists is whole (an ONNX graph parses, an .npz
    opens); OSError otherwise."""
    import json

    import onnx

    from torchsil.runtime.atomic import check_json, check_npz

    check_json(folder / "meta.json")
    meta = json.loads((folder / "meta.json").read_text(encoding="utf-8"))
    for name in meta.get("files", {}).values():
        path = folder / name
        if name.endswith(".npz"):
            check_npz(path, ())
            continue
        try:
            onnx.load(str(path), load_external_data=False)
        except Exception as err:  # noqa: BLE001 - protobuf's DecodeError and friends
            raise OSError(f"{name} does not read back ({type(err).__name__}; is the disk full?)") from None

