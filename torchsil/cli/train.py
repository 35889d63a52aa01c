"""``torchsil train``: train and evaluate a tracker (:func:`torchsil.training.pipeline.train`), print the summary.

    torchsil train                                    # the embedded DeepMimic clips (pybullet_data)
    torchsil train --train A.bvh B.bvh --val V.bvh --test T.bvh --out runs/mine
    torchsil train --sweep-damping                    # also the paper's fig. 3 (test error against s)

Checked before any work: every numeric flag against the one table of bounds (the :class:`TrainConfig` fields'
:class:`~torchsil.training.config.Bounds`), --fps in [1, 1000], every motion spec (files exist and parse, each
motion between :data:`~torchsil.mocap.sources.MIN_MOTION_FRAMES` = 3 and
:data:`~torchsil.mocap.sources.MAX_RESAMPLED_FRAMES` frames at --fps, named by file; --val and --test on the
training skeleton), --out writable, --device available, and the run's size: frames at --fps × --views × renders
per view (:func:`~torchsil.training.config.render_cost`; frames rendered ∝ fps) warns above
:data:`~torchsil.training.config.WARN_TRAIN_RENDERS` and is refused above
:data:`~torchsil.training.config.MAX_TRAIN_RENDERS` (the environment's TORCHSIL_MAX_TRAIN_RENDERS raises it).
Writes model.pt, report.json and the plots to --out as one output set (:func:`torchsil.runtime.atomic.output_set`:
all renamed in together, or none, each read back first); --out is locked for the run (a second run onto it is
refused) and must be writable inside; a full disk or a write error is one line with the earlier outputs intact.
"""
from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from torchsil.cli._common import (CLIError, check_device, check_fps, check_input_file, check_output_dir,
                                  lock_outputs)

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``train`` and its flags (:func:`torchsil.training.config.add_config_arguments`)."""
    from torchsil.training.config import add_config_arguments

    p = subparsers.add_parser("train", help="train and evaluate a tracker; write model.pt, report.json, plots",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arguments(p)
    return p


def _check_spec(spec: str, fps: float, flag: str):
    """What a motion spec resolves to, checked: a readable file that parses (a .bvh, a DeepMimic .txt) or a
    DeepMimic clip name, at least :data:`~torchsil.mocap.sources.MIN_MOTION_FRAMES` and at most
    :data:`~torchsil.mocap.sources.MAX_RESAMPLED_FRAMES` frames at ``fps``. Returns ``(motion at its own rate,
    frames at fps)``; nothing is resampled here."""
    from torchsil.mocap.bvh import BVHError
    from torchsil.mocap.deepmimic import default_clips
    from torchsil.mocap.sources import check_motion_frames, load_motion, parse_spec

    try:
        src, _ = parse_spec(spec)
    except ValueError as err:
        raise CLIError(f"{flag}: {err}") from None
    path = Path(src)
    if path.suffix.lower() == ".bvh":
        check_input_file(path, flag, "BVH file")
    elif path.suffix.lower() == ".txt" and path.exists():
        check_input_file(path, flag, "DeepMimic .txt file")
    elif src not in default_clips():
        raise CLIError(f"{flag} '{spec}' is neither a .bvh/.txt file nor a DeepMimic clip name")
    try:
        motion = load_motion(spec, fps=None)
        frames = check_motion_frames(motion, spec, fps)
    except (BVHError, ValueError) as err:  # a file that does not parse, a clip too short or too long
        raise CLIError(f"{flag}: {err}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise CLIError(f"{flag} '{spec}' cannot be read ({err})") from None
    return motion, frames


def _check_motions(cfg) -> int:
    """Every motion spec checked (:func:`_check_spec`), on the first training motion's skeleton; returns the
    training frames at ``cfg.fps``."""
    from torchsil.mocap.sources import align_to_skeleton

    skeleton, frames = None, 0
    specs = [("--train", s) for s in cfg.train] + [("--val", cfg.val), ("--test", cfg.test)]
    for flag, spec in specs:
        motion, n = _check_spec(spec, cfg.fps, flag)
        if skeleton is None:
            skeleton = motion.skeleton
        else:
            try:
                align_to_skeleton(motion, skeleton)
            except ValueError as err:
                raise CLIError(f"{flag} '{spec}' is on another skeleton than --train '{cfg.train[0]}' ({err})") \
                    from None
        if flag == "--train":
            frames += n
    return frames


def _check_cost(cfg, frames: int) -> None:
    """The run's size before any render (:func:`torchsil.training.config.render_cost`): one warning line above
    WARN_TRAIN_RENDERS, refused above the ceiling (MAX_TRAIN_RENDERS, or TORCHSIL_MAX_TRAIN_RENDERS)."""
    from torchsil.training.config import (DEFAULT_TRAIN_RENDERS, MAX_TRAIN_RENDERS_ENV, WARN_TRAIN_RENDERS,
                                          ConfigError, max_train_renders, render_cost)

    try:
        ceiling = max_train_renders()
    except ConfigError as err:
        raise CLIError(str(err)) from None
    cost = render_cost(cfg, frames)
    what = (f"{cost.frames} training frames at --fps {cfg.fps:g} x {cost.views} views x {cost.per_view} "
            f"render(s) per view = {cost.renders:,} training silhouettes ({cost.renders / DEFAULT_TRAIN_RENDERS:.1f}x "
            f"the default run's {DEFAULT_TRAIN_RENDERS:,}, about 4 min on 2 cores; the time grows at least in "
            f"proportion)")
    if cost.renders > ceiling:
        others = ", ".join(f for f in ("--fps", "--views", "--appearance-copies") if f != cost.driver)
        raise CLIError(f"{cost.driver} drives this run over the ceiling: {what}; at most {ceiling:,} are allowed: "
                       f"lower {cost.driver} (or {others}), or set {MAX_TRAIN_RENDERS_ENV} to allow more")
    if cost.renders > WARN_TRAIN_RENDERS:
        print(f"torchsil train: warning: a long run: {what}; {cost.driver} drives it", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Check everything, train, print :func:`~torchsil.training.pipeline.summary_table`; return the exit status."""
    try:
        from torchsil.mocap.bvh import BVHError
        from torchsil.training.pipeline import summary_table, train
    except ImportError as err:  # the deployment install (no torch): one line, not a traceback
        raise CLIError(f"'train' needs a package that is not installed here ({err}); install torchsil[train]") \
            from None
    from torchsil.training.config import config_from_args

    from torchsil.training.domain_gap import check_appearance_config

    try:  # every numeric flag from the one table of bounds (TrainConfig's fields), then the appearance fields
        cfg = config_from_args(args)
        cfg.validate()
        check_appearance_config(cfg)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None
    check_fps(cfg.fps)
    check_device(cfg.device)
    check_output_dir(Path(cfg.out), "--out")
    _check_cost(cfg, _check_motions(cfg))
    from torchsil.runtime.atomic import OutputError

    with contextlib.ExitStack() as held:
        lock_outputs({Path(cfg.out): "--out"}, held, writable=[Path(cfg.out)])
        try:
            _, report = train(cfg)
        except OutputError as err:  # a full disk, a write error, a file that does not read back
            kept = "" if err.partial else "; the earlier outputs are unchanged"
            raise CLIError(f"cannot write --out '{cfg.out}' ({err.path.name}): {err.reason}{kept}") from None
        except (BVHError, FileNotFoundError, IsADirectoryError) as err:
            raise CLIError(str(err)) from None
    print()
    print(summary_table(report))
    print(f"\nwrote {cfg.out}/model.pt, report.json and plots")
    return 0
