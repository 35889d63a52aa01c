"""``torchsil train``: train and evaluate a tracker (:func:`torchsil.training.pipeline.train`), print the summary.

    torchsil train                                    # the embedded DeepMimic clips (pybullet_data)
    torchsil train --train A.bvh B.bvh --val V.bvh --test T.bvh --out runs/mine
    torchsil train --sweep-damping                    # also the paper's fig. 3 (test error against s)

Checked before any work: the config's values, --fps in [1, 1000], every motion spec (files exist and parse, no
resampled motion over :data:`torchsil.mocap.sources.MAX_RESAMPLED_FRAMES` frames), --out writable, --device
available. Writes model.pt, report.json and the plots to --out.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from torchsil.cli._common import CLIError, check_device, check_fps, check_input_file, check_output_dir

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``train`` and its flags (:func:`torchsil.training.config.add_config_arguments`)."""
    from torchsil.training.config import add_config_arguments

    p = subparsers.add_parser("train", help="train and evaluate a tracker; write model.pt, report.json, plots",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arguments(p)
    return p


def _check_spec(spec: str, fps: float, flag: str) -> None:
    """A motion spec names a readable file that parses, or a DeepMimic clip; its resampled length is bounded."""
    from torchsil.mocap.bvh import BVHError, load_bvh
    from torchsil.mocap.deepmimic import default_clips
    from torchsil.mocap.sources import MAX_RESAMPLED_FRAMES, parse_spec

    try:
        src, repeat = parse_spec(spec)
    except ValueError as err:
        raise CLIError(f"{flag}: {err}") from None
    path = Path(src)
    if path.suffix.lower() == ".bvh":
        check_input_file(path, flag, "BVH file")
        try:
            motion = load_bvh(path)
        except BVHError as err:
            raise CLIError(f"{flag}: {err}") from None
        seconds = (motion.num_frames * repeat - 1) * motion.frame_time
        n_new = int(math.floor(seconds * fps + 1e-6)) + 1
        if n_new > MAX_RESAMPLED_FRAMES:
            raise CLIError(f"{flag} '{spec}': {seconds:g} s at {fps:g} fps would be {n_new} frames, more than the "
                           f"{MAX_RESAMPLED_FRAMES} allowed")
    elif path.suffix.lower() == ".txt" and path.exists():
        check_input_file(path, flag, "DeepMimic .txt file")
    elif src not in default_clips():
        raise CLIError(f"{flag} '{spec}' is neither a .bvh/.txt file nor a DeepMimic clip name")


def run(args: argparse.Namespace) -> int:
    """Check everything, train, print :func:`~torchsil.training.pipeline.summary_table`; return the exit status."""
    try:
        from torchsil.mocap.bvh import BVHError
        from torchsil.training.pipeline import summary_table, train
    except ImportError as err:  # the deployment install (no torch): one line, not a traceback
        raise CLIError(f"'train' needs a package that is not installed here ({err}); install torchsil[train]") \
            from None
    from torchsil.training.config import config_from_args

    try:
        cfg = config_from_args(args)
        cfg.validate()
    except ValueError as err:
        raise CLIError(str(err)) from None
    check_fps(cfg.fps)
    check_device(cfg.device)
    check_output_dir(Path(cfg.out), "--out")
    for spec in cfg.train:
        _check_spec(spec, cfg.fps, "--train")
    _check_spec(cfg.val, cfg.fps, "--val")
    _check_spec(cfg.test, cfg.fps, "--test")
    try:
        _, report = train(cfg)
    except (BVHError, FileNotFoundError, IsADirectoryError) as err:
        raise CLIError(str(err)) from None
    print()
    print(summary_table(report))
    print(f"\nwrote {cfg.out}/model.pt, report.json and plots")
    return 0
