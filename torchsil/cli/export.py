"""``torchsil export``: a trained model to ONNX for the torch-free runtime (:class:`torchsil.runtime.OnnxTracker`).

    torchsil export --model runs/default/model.pt --out exports/default

Writes ``tracker_step.onnx``, ``observation.onnx``, ``descriptor.onnx`` and ``meta.json``
(:func:`torchsil.deploy.onnx_export.export_onnx`) into a temporary folder beside --out and swaps it in whole, so
--out holds either the previous export or the new one, never a mixture; a non-empty --out that is not an
export (no meta.json) is refused, since it would be replaced whole. meta.json also gets the training
framing (``"framing"``: fill and centre of the training renders, and ``"image_size"``) that ``torchsil track
--onnx`` needs to frame video silhouettes without torch.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import warnings
from pathlib import Path

from torchsil.cli._common import CLIError, check_input_file, check_output_dir, say

__all__ = ["register", "run", "add_framing"]


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("export", help="export a model to ONNX graphs + meta.json (the torch-free runtime)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="model.pt written by torchsil train")
    p.add_argument("--out", type=Path, required=True, help="folder for the ONNX graphs and meta.json (replaced whole)")
    p.add_argument("--example-batch", type=int, default=2, help="batch size traced (the graphs take any batch)")
    p.add_argument("--verbose", action="store_true", help="show the exporter's warnings")
    p.add_argument("--quiet", action="store_true", help="no stage messages")
    return p


def load_checked_model(path: Path, flag: str = "--model"):
    """``(payload, tracker)`` of a model file, every user error (missing, a folder, not a model) as a CLIError."""
    from torchsil.tracking.model_io import ModelFormatError, load_model, read_model_file

    check_input_file(path, flag, "model.pt file")
    try:
        payload = read_model_file(path)
        tracker = load_model(path)
    except ModelFormatError as err:
        raise CLIError(str(err)) from None
    except (KeyError, TypeError, ValueError, RuntimeError) as err:  # a payload of the right format, damaged inside
        raise CLIError(f"{flag} '{path}' is damaged or from another torchsil ({type(err).__name__}: {err})") from None
    return payload, tracker


def add_framing(export_dir: Path, payload: dict, tracker) -> dict:
    """Store the training framing (:func:`torchsil.cli.track.training_framing`) in ``export_dir/meta.json``."""
    from torchsil.cli.track import _training_camera, training_framing

    camera = _training_camera(payload)
    fr = training_framing(tracker.codec, camera)
    meta_path = export_dir / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["image_size"] = int(camera.image_size[0])
    meta["framing"] = {"fill": float(fr.fill), "centre_u": float(fr.centre_u), "centre_v": float(fr.centre_v)}
    tmp = meta_path.with_name(meta_path.name + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, meta_path)
    return meta


def run(args: argparse.Namespace) -> int:
    """Check, export into a temporary folder, add the framing, swap the folder in; return the exit status."""
    from torchsil.runtime.atomic import atomic_dir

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
    payload, tracker = load_checked_model(args.model)
    from torchsil.deploy.onnx_export import export_onnx

    if not args.verbose:
        logging.getLogger("torch.onnx").setLevel(logging.ERROR)  # e.g. "torchvision is not installed"
    out.parent.mkdir(parents=True, exist_ok=True)
    say(args.quiet, f"exporting {args.model}")
    with atomic_dir(out) as tmp:
        with warnings.catch_warnings():
            if not args.verbose:
                warnings.simplefilter("ignore")
            paths = export_onnx(tracker, tmp, train_config=payload.get("train_config") or {},
                                example_batch=args.example_batch)
        add_framing(tmp, payload, tracker)
        sizes = {name: p.stat().st_size for name, p in paths.items()}
    for name, path in paths.items():
        print(f"{name:>13}: {out / path.name} ({sizes[name] / 1024:.0f} KiB)")
    return 0
