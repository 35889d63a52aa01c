"""Where motions come from: DeepMimic clip names, DeepMimic .txt files and BVH files, by one spec string.

A spec is a path or a DeepMimic clip name, optionally followed by ``:xN`` to repeat a looping clip N times with
the root carried on (``walker/turn_left0:x12`` walks twelve cycles of a left turn: a full circle).
"""
from __future__ import annotations

import re
from pathlib import Path

from .bvh import load_bvh
from .deepmimic import default_clips, load_deepmimic
from .motion import Motion

__all__ = ["load_motion", "parse_spec"]

_REPEAT = re.compile(r"^(?P<src>.+?):x(?P<n>\d+)$")


def parse_spec(spec: str) -> tuple[str, int]:
    """``"walker/turn_left0:x12"`` → ``("walker/turn_left0", 12)``; no suffix → repeat 1."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"a motion spec must be a non-empty string (path or clip name), got {spec!r} instead")
    m = _REPEAT.match(spec)
    if m:
        n = int(m["n"])
        if n < 1:
            raise ValueError(f"motion spec {spec!r}: the repeat count after ':x' must be >= 1")
        return m["src"], n
    return spec, 1


def load_motion(spec: str, *, fps: float | None = 30.0) -> Motion:
    """Load one motion from a spec, resampled to ``fps`` (None keeps the file's rate).

    Raises:
        FileNotFoundError: a path that does not exist and is not a DeepMimic clip name.
    """
    src, repeat = parse_spec(spec)
    path = Path(src)
    if path.suffix.lower() == ".bvh":
        if not path.is_file():
            raise FileNotFoundError(f"motion spec {spec!r}: no BVH file at {path}")
        motion = load_bvh(path)
        if repeat > 1:
            motion = motion.repeat(repeat)
    elif path.suffix.lower() == ".txt" and path.is_file():
        motion = load_deepmimic(path, repeat=repeat)
    elif src in default_clips():
        motion = load_deepmimic(src, repeat=repeat)
    else:
        raise FileNotFoundError(
            f"motion spec {spec!r} is neither a .bvh/.txt file nor a DeepMimic clip; clips: {default_clips()}")
    if fps is not None and abs(motion.fps - fps) > 1e-6:
        motion = motion.resample(fps)
    return motion
