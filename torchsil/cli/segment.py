"""``torchsil segment``: one 8-bit PNG person mask (255 = person, 0 = not) per input frame.

    python -m torchsil segment --video clip.mp4 --out masks/                 # masks/00000.png, 00001.png, ...
    python -m torchsil segment --frames shots/ --out masks/ --segmenter mog2  # shots/00012.jpg → masks/00012.png

The subcommand's contract with :mod:`torchsil.cli`: ``register(subparsers)`` adds it, ``run(args) -> int`` runs it.

Naming: ``--frames DIR`` takes the folder's images (.png .jpg .jpeg .bmp .tif .tiff .webp, natural name order) and
names each mask after its image (``00012.jpg`` → ``00012.png``); ``--video`` names masks ``%05d.png`` by frame
index (0 first). The learned segmenter reads the images one at a time and follows the person from one image to the
next (images of different sizes are fine: a new size starts afresh); ``median`` and ``mog2`` need all frames of
one size. Bad input gives one line on stderr and exit status 2; an input image is
never overwritten (an ``--out`` equal to ``--frames`` is refused when a mask would replace an input PNG).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from torchsil.runtime import segment as S
from torchsil.runtime import video as V

EXIT_OK, EXIT_USAGE = 0, 2
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


class SegmentCLIError(ValueError):
    """Bad input of ``torchsil segment``; the message is printed as one line."""


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``segment`` subcommand to an ``argparse`` subparsers object; returns its parser."""
    p = subparsers.add_parser("segment", help="write one PNG person mask per frame of a video or image folder",
                              description="Person masks (8-bit PNG, 255 = person) for every frame of a video or "
                                          "every image of a folder.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", type=Path, help="a video file (any format OpenCV reads); masks named %%05d.png")
    src.add_argument("--frames", type=Path, help="a folder of images; each mask is named after its image (.png)")
    p.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    p.add_argument("--segmenter", choices=S.SEGMENTERS, default=None,
                   help=f"backend (default: {S.default_segmenter()}, i.e. 'learned' where its models are installed)")
    p.add_argument("--max-frames", type=int, help="only the first N frames")
    p.add_argument("--max-height", type=int, help="downscale taller video frames to this height first")
    p.add_argument("--threads", type=int, default=1, help="ONNX Runtime threads of the learned segmenter")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)
    return p


def _fail(msg: str) -> int:
    print(f"torchsil segment: error: {msg}", file=sys.stderr, flush=True)
    return EXIT_USAGE


def _natural(p: Path) -> list[Any]:
    return V._natural_key(p.name)


def list_frames(folder: Path) -> list[Path]:
    """The folder's image files in natural name order; errors for a missing folder, none, or name clashes."""
    if not folder.exists():
        raise SegmentCLIError(f"--frames folder '{folder}' does not exist")
    if not folder.is_dir():
        raise SegmentCLIError(f"--frames '{folder}' is not a folder")
    files = sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES), key=_natural)
    if not files:
        raise SegmentCLIError(f"--frames folder '{folder}' holds no image ({' '.join(IMAGE_SUFFIXES)})")
    seen: dict[str, Path] = {}
    for f in files:
        if f.stem in seen:
            raise SegmentCLIError(f"--frames '{seen[f.stem].name}' and '{f.name}' would both write mask "
                                  f"'{f.stem}.png'")
        seen[f.stem] = f
    return files


def mask_names(inputs: Sequence[Path] | int) -> list[str]:
    """Output file names: ``stem.png`` per input image, or ``%05d.png`` for ``n`` video frames."""
    if isinstance(inputs, int):
        return [f"{t:05d}.png" for t in range(inputs)]
    return [f"{p.stem}.png" for p in inputs]


def _prepare_out(out: Path, inputs: Sequence[Path] = ()) -> None:
    if out.exists() and not out.is_dir():
        raise SegmentCLIError(f"--out '{out}' exists and is not a folder")
    clash = {p.resolve() for p in inputs} & {(out / n).resolve() for n in mask_names(inputs)} if inputs else set()
    if clash:
        raise SegmentCLIError(f"--out '{out}' would overwrite input image '{sorted(clash)[0].name}': choose "
                              f"another output folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SegmentCLIError(f"--out '{out}' cannot be created: {err.strerror or err}") from err


def _write(path: Path, mask: np.ndarray) -> None:
    if not cv2.imwrite(str(path), mask.astype(np.uint8) * np.uint8(255)):
        raise SegmentCLIError(f"mask '{path}' cannot be written")


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)  # 8-bit BGR whatever the file's depth or channels
    if img is None:
        raise SegmentCLIError(f"--frames image '{path}' cannot be read as an image")
    return img


def run(args: argparse.Namespace) -> int:
    """Run ``torchsil segment`` with parsed arguments; returns the exit status (0 ok, 2 bad input)."""
    try:
        return _run(args)
    except (SegmentCLIError, V.VideoError, S.SegmenterError) as err:
        return _fail(str(err))


def _run(args: argparse.Namespace) -> int:
    if args.max_frames is not None and args.max_frames < 1:
        raise SegmentCLIError(f"--max-frames must be at least 1, got {args.max_frames}")
    if args.max_height is not None and args.max_height < 8:
        raise SegmentCLIError(f"--max-height must be at least 8, got {args.max_height}")
    if args.threads < 1:
        raise SegmentCLIError(f"--threads must be at least 1, got {args.threads}")
    name = args.segmenter or S.default_segmenter()
    options = {"threads": args.threads} if name == "learned" else {}
    progress = not args.quiet
    if args.video is not None:
        _prepare_out(args.out)  # before decoding: a bad --out fails at once
        frames, _ = V.read_video(args.video, args.max_frames, max_height=args.max_height)
        if args.video.resolve() in {(args.out / n).resolve() for n in mask_names(len(frames))}:
            raise SegmentCLIError(f"--out '{args.out}' would overwrite the input video '{args.video.name}'")
        segmenter = S.make_segmenter(name, **options)
        masks = S.segment_frames(frames, segmenter, progress=progress)
        for mask, fname in zip(masks, mask_names(len(masks))):
            _write(args.out / fname, mask)
        n = len(masks)
    else:
        files = list_frames(args.frames)[:args.max_frames]
        _prepare_out(args.out, files)
        segmenter = S.make_segmenter(name, **options)
        names = mask_names(files)
        if isinstance(segmenter, S.LearnedSegmenter):  # image by image, following the person across images
            images = (_read_image(f) for f in S._progress(files, progress, "segment"))
            for out, fname in zip(segmenter.stream(images), names):
                _write(args.out / fname, out.mask)
        elif segmenter.per_frame:
            for f, fname in zip(S._progress(files, progress, "segment"), names):
                _write(args.out / fname, segmenter.segment(_read_image(f)[None])[0])
        else:
            frames = [_read_image(f) for f in files]
            sizes = {im.shape for im in frames}
            if len(sizes) > 1:
                raise SegmentCLIError(f"--frames images differ in size ({len(sizes)} sizes); the '{name}' "
                                      f"segmenter needs one size (the learned one does not)")
            for mask, fname in zip(segmenter.segment(np.stack(frames), progress=progress), names):
                _write(args.out / fname, mask)
        n = len(files)
    if not args.quiet:
        print(f"[torchsil] {n} masks ({name}) written to {args.out}", file=sys.stderr, flush=True)
    return EXIT_OK
