"""``torchsil segment``: one 8-bit PNG person mask (255 = person, 0 = not) per input frame.

    python -m torchsil segment --video clip.mp4 --out masks/                 # masks/00000.png, 00001.png, ...
    python -m torchsil segment --frames shots/ --out masks/ --segmenter mog2  # shots/00012.jpg → masks/00012.png

The subcommand's contract with :mod:`torchsil.cli`: ``register(subparsers)`` adds it, ``run(args) -> int`` runs it.

Naming: ``--frames DIR`` takes the folder's images (.png .jpg .jpeg .bmp .tif .tiff .webp, natural name order) and
names each mask after its image (``00012.jpg`` → ``00012.png``); ``--video`` names masks ``%05d.png`` by frame
index (0 first). The learned segmenter reads the images one at a time and follows the person from one image to the
next (images of different sizes are fine: a new size starts afresh); ``median`` and ``mog2`` need all frames of
one size. Bad input gives one line on stderr and exit status 2.

Memory stays flat with the clip's length: frames are decoded (or read) one at a time and each mask is written as it
comes (:meth:`torchsil.runtime.segment.Segmenter.stream_masks`; ``median`` and ``mog2`` read the clip twice, the
background first).

One unit of output: the masks go into a temporary folder beside ``--out`` that is swapped in whole at the end
(:func:`torchsil.runtime.atomic.atomic_dir`), so ``--out`` holds exactly this run's masks (a shorter run leaves
none of an earlier run's), or, after an error, a full disk or an interrupt, the previous masks untouched. Hence
``--out`` must be a new folder, an empty one, or one holding only masks (8-bit grey PNGs: an earlier run's);
anything else there (an input image, other files) is refused before any work. Every ``--frames`` image is checked
up front (it opens and OpenCV knows its format), so a text file named ``.png`` fails at once, naming it.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path
from typing import Any, Iterator, Sequence

import cv2
import numpy as np

from torchsil.cli._common import CLIError, lock_outputs
from torchsil.runtime import segment as S
from torchsil.runtime import video as V
from torchsil.runtime.atomic import atomic_dir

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


def scan_frames(files: Sequence[Path], flag: str = "--frames") -> None:
    """Every image opens and OpenCV knows its format (its signature), before any frame is decoded.

    A text file named ``.png`` or an empty file fails here, naming it; a file with a good header but a damaged
    body still fails when it is decoded (:func:`read_image`). Checking the signature costs about 15 µs a file (a
    full decode of a 640 × 360 PNG 5 ms), so a folder of thousands of images is scanned in well under a second.

    Raises:
        SegmentCLIError: the first file that cannot be read as an image.
    """
    for f in files:
        try:
            ok = f.stat().st_size > 0 and cv2.haveImageReader(str(f))
        except OSError:
            ok = False
        if not ok:
            raise SegmentCLIError(f"{flag} image '{f}' cannot be read as an image (not an image file, or empty)")


class FrameFolder:
    """The images of ``--frames`` as a re-iterable clip: each pass reads them afresh, one at a time.

    Args:
        files: the images, in order (:func:`list_frames`).
        max_height: downscale taller images to this height (area interpolation, aspect kept), as
            :class:`torchsil.runtime.video.VideoClip` does.
        one_size: when given, every image must have the first one's size; the text says who needs it (it ends
            the error message).

    ``len``, :meth:`count` and :meth:`sample` (the images at some indices) serve the background segmenters' first
    pass (:meth:`torchsil.runtime.segment.Segmenter.stream_masks`).
    """

    def __init__(self, files: Sequence[Path], *, max_height: int | None = None, one_size: str | None = None,
                 flag: str = "--frames") -> None:
        self.files, self.max_height, self.one_size, self.flag = list(files), max_height, one_size, flag

    def __len__(self) -> int:
        return len(self.files)

    def count(self) -> int:
        """The number of images (no image is read)."""
        return len(self.files)

    def _read(self, t: int) -> np.ndarray:
        img = read_image(self.files[t], self.flag)
        if self.max_height is not None and img.shape[0] > self.max_height:
            width = max(1, int(round(img.shape[1] * self.max_height / img.shape[0])))
            img = cv2.resize(img, (width, self.max_height), interpolation=cv2.INTER_AREA)
        return img

    def __iter__(self) -> Iterator[np.ndarray]:
        first: tuple[int, ...] | None = None
        for t in range(len(self.files)):
            img = self._read(t)
            if self.one_size is not None and first is not None and img.shape != first:
                raise SegmentCLIError(f"{self.flag} images differ in size: '{self.files[t].name}' is {img.shape[1]}x"
                                      f"{img.shape[0]}, '{self.files[0].name}' {first[1]}x{first[0]}; "
                                      f"{self.one_size}")
            first = first or img.shape
            yield img

    def sample(self, indices: Sequence[int]) -> np.ndarray:
        """The images at ``indices``, stacked (each checked against the first image's size when ``one_size``)."""
        imgs = [self._read(int(t)) for t in indices]
        first = self._read(0).shape if self.one_size is not None else None
        for t, img in zip(indices, imgs):
            if first is not None and img.shape != first:
                raise SegmentCLIError(f"{self.flag} images differ in size: '{self.files[int(t)].name}' is "
                                      f"{img.shape[1]}x{img.shape[0]}, '{self.files[0].name}' {first[1]}x{first[0]}; "
                                      f"{self.one_size}")
        return np.stack(imgs)


def _is_mask_png(path: Path) -> bool:
    """An 8-bit greyscale PNG, as this command writes (the signature and IHDR chunk: 26 bytes read)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(26)
    except OSError:
        return False
    return (len(head) == 26 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and head[24] == 8
            and head[25] == 0)


def check_out(out: Path, inputs: Sequence[Path] = (), video: Path | None = None) -> None:
    """``--out`` is a new folder, an empty one, or one that holds only masks (8-bit grey PNGs, what an earlier run
    wrote): it is replaced whole. Never an input's folder.

    Raises:
        SegmentCLIError: ``--out`` is a file, would replace an input, or holds other files (named).
    """
    if out.exists() and not out.is_dir():
        raise SegmentCLIError(f"--out '{out}' exists and is not a folder")
    clash = {p.resolve() for p in inputs} & {(out / n).resolve() for n in mask_names(inputs)} if inputs else set()
    if clash:
        raise SegmentCLIError(f"--out '{out}' would overwrite input image '{sorted(clash)[0].name}': choose "
                              f"another output folder")
    root = os.path.realpath(out)
    for p in ([video] if video is not None else []) + list(inputs[:1]):
        if os.path.commonpath([root, os.path.realpath(p)]) == root:
            what = f"the input video '{p.name}'" if p == video else f"the input images ('{p.name}')"
            raise SegmentCLIError(f"--out '{out}' would overwrite {what}: the folder is replaced whole; choose "
                                  f"another output folder")
    if out.is_dir():
        try:
            entries = sorted(out.iterdir())
        except OSError as err:
            raise SegmentCLIError(f"--out '{out}' cannot be listed: {err.strerror or err}") from None
        others = [e for e in entries if not (e.is_file() and e.suffix == ".png" and _is_mask_png(e))]
        if others:
            raise SegmentCLIError(f"--out '{out}' holds files that are not masks of an earlier 'torchsil segment' run "
                                  f"('{others[0].name}'); it would be replaced whole: name a new or empty folder, or "
                                  f"one of earlier masks")


def _prepare_out(out: Path, inputs: Sequence[Path] = (), video: Path | None = None) -> None:
    check_out(out, inputs, video)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SegmentCLIError(f"--out '{out}': its folder '{out.parent}' cannot be created: "
                              f"{err.strerror or err}") from err
    if not os.access(out.parent, os.W_OK | os.X_OK):
        raise SegmentCLIError(f"--out '{out}': its folder '{out.parent}' is not writable")


def _write(path: Path, mask: np.ndarray) -> None:
    """One mask PNG (the bytes ``cv2.imwrite`` writes), fsynced; a full disk or write error raises OSError."""
    ok, buf = cv2.imencode(".png", mask.astype(np.uint8) * np.uint8(255))
    if not ok:
        raise SegmentCLIError(f"mask '{path.name}' cannot be encoded as PNG")
    with open(path, "wb") as fh:
        fh.write(buf.tobytes())
        fh.flush()
        os.fsync(fh.fileno())


def read_image(path: Path, flag: str = "--frames") -> np.ndarray:
    """One image as 8-bit BGR ``[H, W, 3]`` (whatever the file's depth or channels); SegmentCLIError if unreadable."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise SegmentCLIError(f"{flag} image '{path}' cannot be read as an image")
    return img


def run(args: argparse.Namespace) -> int:
    """Run ``torchsil segment`` with parsed arguments; returns the exit status (0 ok, 2 bad input)."""
    try:
        with contextlib.ExitStack() as held:  # --out locked for the run: a second segment onto it is refused
            lock_outputs({args.out: "--out"}, held)
            return _run(args)
    except (SegmentCLIError, CLIError, V.VideoError, S.SegmenterError) as err:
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
    if args.video is not None:
        clip: Any = V.VideoClip(args.video, args.max_frames, max_height=args.max_height)  # opens it: errors at once
        _prepare_out(args.out, video=args.video)
        names = None
    else:
        files = list_frames(args.frames)[:args.max_frames]
        scan_frames(files)  # a file that is no image fails here, before anything is written
        _prepare_out(args.out, files)
        one_size = None if name == "learned" else f"the '{name}' segmenter needs one size (the learned one does not)"
        clip, names = FrameFolder(files, max_height=args.max_height, one_size=one_size), mask_names(files)
    segmenter = S.make_segmenter(name, **options)
    n = _write_masks(args.out, segmenter.stream_masks(clip, progress=not args.quiet), names)
    if not args.quiet:
        print(f"[torchsil] {n} masks ({name}) written to {args.out}", file=sys.stderr, flush=True)
    return EXIT_OK


def _write_masks(out: Path, masks: Iterator[np.ndarray], names: Sequence[str] | None) -> int:
    """Each mask into a temporary folder beside ``out``, swapped in whole at the end (:func:`atomic_dir`): ``out``
    holds this run's masks and nothing else, or (after an error or an interrupt) the previous ones untouched."""
    n = 0
    try:
        with atomic_dir(out) as tmp:
            for n, mask in enumerate(masks, 1):
                _write(tmp / (names[n - 1] if names is not None else f"{n - 1:05d}.png"), mask)
            written = sum(1 for p in tmp.iterdir() if p.suffix == ".png")
            if written != n:
                raise SegmentCLIError(f"--out '{out}': {written} of {n} masks were written")
    except OSError as err:
        raise SegmentCLIError(f"cannot write masks into '{out}': {err.strerror or err} (the previous masks, if "
                              f"any, are left as they were)") from None
    return n
