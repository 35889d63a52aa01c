"""BVH (Biovision hierarchy) motion capture files in and out.

``load_bvh`` reads real files in the wild: any rotation channel order per joint (CMU 3dsMax-friendly files
mix ZYX and ZXY), a root with three position channels (any order) and 0-3 rotation channels, other joints
with 0-3 rotation channels, ``End Site`` blocks, CRLF or LF line ends, any units, Y-up or Z-up. Joints are
kept in file order and found by name (:meth:`torchsil.mocap.skeleton.Skeleton.index`), so files that list the same
joints in another order load correctly. Position channels on joints other than the root are not supported:
such a file raises :class:`BVHError` naming the joint.

Every malformed file raises :class:`BVHError` naming the file, the line number and what was expected;
nothing half-loaded is returned. ``save_bvh`` writes atomically (temporary file + rename).

Implements no paper equation: BVH captures are the training motions of Agarwal & Triggs (2004) §7.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import torch

from torchsil._checks import check_param
from torchsil.mocap.motion import Motion
from torchsil.mocap.skeleton import Skeleton
from torchsil.runtime.bvh import MAX_FRAME_TIME, MIN_FRAME_TIME, BVHHierarchy, write_bvh

__all__ = ["BVHError", "load_bvh", "save_bvh", "guess_up_axis", "hierarchy_of"]

_TOKEN = re.compile(r"[{}]|[^\s{}]+")


class BVHError(ValueError):
    """A malformed BVH file: the message names the file, the line and what was expected.

    Attributes:
        path: the file.
        line: 1-based line number (0 when the problem is the file as a whole).
    """

    def __init__(self, path: str | os.PathLike, line: int, message: str) -> None:
        self.path = str(path)
        self.line = int(line)
        super().__init__(f"{self.path}:{self.line}: {message}")


def _canonical_channel(name: str) -> tuple[str, str] | None:
    n = name.lower()
    if len(n) >= 9 and n[0] in "xyz" and n[1:] in ("rotation", "position"):
        return n[0].upper(), n[1:]
    return None


class _Tokens:
    """Hierarchy tokens with their line numbers."""

    def __init__(self, path: str, lines: list[str], start: int, stop: int) -> None:
        self.path = path
        self.items: list[tuple[str, int]] = []
        for i in range(start, stop):
            for tok in _TOKEN.findall(lines[i]):
                self.items.append((tok, i + 1))
        self.pos = 0
        self.end_line = stop + 1  # the MOTION line (1-based)

    def peek(self) -> tuple[str, int] | None:
        return self.items[self.pos] if self.pos < len(self.items) else None

    def next(self, expected: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise BVHError(self.path, self.end_line, f"expected {expected}, got the end of the HIERARCHY section")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok.upper() != word.upper():
            raise BVHError(self.path, line, f"expected {word!r}, got {tok!r}")
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            v = float(tok)
        except ValueError:
            raise BVHError(self.path, line, f"expected {what} (a number), got {tok!r}") from None
        if not math.isfinite(v):
            raise BVHError(self.path, line, f"expected {what} (a finite number), got {tok!r}")
        return v

    def rest_of_line(self, line: int, what: str) -> str:
        words = []
        while self.pos < len(self.items) and self.items[self.pos][1] == line and self.items[self.pos][0] not in "{}":
            words.append(self.items[self.pos][0])
            self.pos += 1
        if not words:
            raise BVHError(self.path, line, f"expected {what} after the keyword, got nothing")
        return " ".join(words)


def _parse_hierarchy(tok: _Tokens):
    """ROOT block -> (names, parents, offsets, channels per joint, end sites)."""
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[tuple[str, str]]] = []
    channel_lines: list[int] = []
    end_sites: dict[int, list[float]] = {}
    path = tok.path

    def joint(parent: int, keyword_line: int) -> None:
        name = tok.rest_of_line(keyword_line, "a joint name")
        if name in names:
            raise BVHError(path, keyword_line, f"expected a unique joint name, got a second joint named {name!r}")
        j = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append([0.0, 0.0, 0.0])
        channels.append([])
        channel_lines.append(keyword_line)
        tok.expect("{")
        seen_offset = False
        while True:
            word, line = tok.next(f"OFFSET, CHANNELS, JOINT, End Site or '}}' in joint {name!r}")
            up = word.upper()
            if up == "}":
                break
            if up == "OFFSET":
                offsets[j] = [tok.number(f"OFFSET {c} of joint {name!r}") for c in "xyz"]
                seen_offset = True
            elif up == "CHANNELS":
                n_tok, n_line = tok.next(f"the channel count of joint {name!r}")
                if not n_tok.isdigit():
                    raise BVHError(path, n_line, f"expected the channel count of joint {name!r} (an integer), got {n_tok!r}")
                chans = []
                for _ in range(int(n_tok)):
                    c_tok, c_line = tok.next(f"a channel name of joint {name!r}")
                    ch = _canonical_channel(c_tok)
                    if ch is None:
                        raise BVHError(path, c_line, f"expected a channel name (Xposition .. Zrotation) for joint "
                                                     f"{name!r}, got {c_tok!r}")
                    if ch in chans:
                        raise BVHError(path, c_line, f"expected each channel once in joint {name!r}, got {c_tok!r} twice")
                    chans.append(ch)
                channels[j] = chans
                channel_lines[j] = line
            elif up == "JOINT":
                if not seen_offset:
                    raise BVHError(path, line, f"expected OFFSET before the children of joint {name!r}")
                joint(j, line)
            elif up == "END":
                site_line = line
                tok.expect("Site")
                tok.expect("{")
                tok.expect("OFFSET")
                site = [tok.number(f"End Site OFFSET {c} of joint {name!r}") for c in "xyz"]
                tok.expect("}")
                if j in end_sites:
                    raise BVHError(path, site_line, f"expected at most one End Site in joint {name!r}, got a second one")
                end_sites[j] = site
            elif up in ("ROOT", "MOTION", "HIERARCHY"):
                raise BVHError(path, line, f"expected '}}' closing joint {name!r} before {word!r} (missing brace)")
            else:
                raise BVHError(path, line, f"expected OFFSET, CHANNELS, JOINT, End Site or '}}' in joint {name!r}, "
                                           f"got {word!r}")
        if not seen_offset:
            raise BVHError(path, keyword_line, f"expected an OFFSET in joint {name!r}")

    first = tok.next("ROOT")
    if first[0].upper() != "ROOT":
        raise BVHError(path, first[1], f"expected ROOT, got {first[0]!r}")
    joint(-1, first[1])
    extra = tok.peek()
    if extra is not None:
        what = "a second ROOT (only one skeleton per file is supported)" if extra[0].upper() == "ROOT" else repr(extra[0])
        raise BVHError(path, extra[1], f"expected MOTION after the root's closing brace, got {what}")
    return names, parents, offsets, channels, channel_lines, end_sites


def guess_up_axis(rest_points: torch.Tensor) -> str:
    """``"y"`` or ``"z"``: the one of the two along which the rest skeleton (joints and end sites) is taller.

    x is never chosen: in a T-pose the arm span along x is about the body height.

    Shape:
        rest_points ``[N, 3]``.
    """
    extent = rest_points.max(dim=0).values - rest_points.min(dim=0).values
    return "y" if float(extent[1]) >= float(extent[2]) else "z"


def _read_lines(path: Path) -> list[str]:
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.splitlines()


def load_bvh(path: str | os.PathLike, up: str | None = None) -> Motion:
    """Read a BVH file into a :class:`~torchsil.mocap.motion.Motion` (float64, CPU).

    Args:
        path: the ``.bvh`` file.
        up: the vertical axis, ``"y"`` or ``"z"``; ``None`` guesses it (:func:`guess_up_axis`).

    Returns:
        the motion: ``root_positions`` from the root's position channels (in x, y, z order whatever the
        file's order), ``euler_deg[t, j]`` the joint's rotation channel values in file order, zero-padded;
        ``skeleton.rotation_orders[j]`` the rotation channel letters. ``name`` is the file stem.

    Raises:
        BVHError: the file is malformed (message: ``file:line: what was expected``), or uses position
            channels on a non-root joint.
        FileNotFoundError: there is no such file.
        IsADirectoryError: ``path`` is a folder.

    Shape:
        root_positions ``[T, 3]``, euler_deg ``[T, J, 3]``, skeleton.offsets ``[J, 3]``.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"'path' must be a str or os.PathLike, got {type(path).__name__} instead")
    if up is not None:
        check_param("up", up, choices=("y", "z"))
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"'{path}' is a folder, not a BVH file")
    if not path.exists():
        raise FileNotFoundError(f"no BVH file at '{path}'")
    lines = _read_lines(path)
    # --- sections ---
    hier = next((i for i, l in enumerate(lines) if l.strip()), None)
    if hier is None:
        raise BVHError(path, 1, "expected HIERARCHY, got an empty file")
    if lines[hier].strip().upper() != "HIERARCHY":
        raise BVHError(path, hier + 1, f"expected HIERARCHY, got {lines[hier].strip()[:40]!r}")
    motion_idx = next((i for i in range(hier + 1, len(lines)) if lines[i].strip().upper() == "MOTION"), None)
    if motion_idx is None:
        raise BVHError(path, len(lines), "expected a MOTION section, got the end of the file (truncated file?)")
    tok = _Tokens(str(path), lines, hier + 1, motion_idx)
    names, parents, offsets, channels, channel_lines, end_sites = _parse_hierarchy(tok)
    # --- channel layout ---
    J = len(names)
    orders: list[str] = []
    root_cols = [-1, -1, -1]
    rot_cols: list[list[int]] = []
    col = 0
    for j, chans in enumerate(channels):
        order, cols = "", []
        for axis, kind in chans:
            if kind == "position":
                if j != 0:
                    raise BVHError(path, channel_lines[j], f"position channels are supported on the root only, "
                                                           f"got {axis}position on joint {names[j]!r}")
                root_cols["XYZ".index(axis)] = col
            else:
                order += axis
                cols.append(col)
            col += 1
        orders.append(order)
        rot_cols.append(cols)
    if -1 in root_cols:
        raise BVHError(path, channel_lines[0], f"expected Xposition, Yposition and Zposition channels on the root "
                                               f"{names[0]!r}, got {[a + k for a, k in channels[0]]}")
    n_channels = col
    # --- MOTION header ---
    i = motion_idx + 1

    def header(i: int, key: str) -> tuple[float, int]:
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise BVHError(path, len(lines), f"expected '{key}: <value>', got the end of the file (truncated file?)")
        text = lines[i].strip()
        if not text.lower().startswith(key.lower()):
            raise BVHError(path, i + 1, f"expected '{key}: <value>', got {text[:40]!r}")
        value = text[len(key):].lstrip().lstrip(":").strip()
        try:
            v = float(value)
        except ValueError:
            raise BVHError(path, i + 1, f"expected a number after '{key}:', got {value!r}") from None
        return v, i + 1

    n_frames_f, i = header(i, "Frames")
    frames_line = i
    if n_frames_f != int(n_frames_f) or n_frames_f < 1:
        raise BVHError(path, frames_line, f"expected a positive integer frame count, got {n_frames_f:g}")
    n_frames = int(n_frames_f)
    frame_time, i = header(i, "Frame Time")
    if not (math.isfinite(frame_time) and MIN_FRAME_TIME <= frame_time <= MAX_FRAME_TIME):
        raise BVHError(path, i, f"expected a positive Frame Time between {MIN_FRAME_TIME:g} and "
                                f"{MAX_FRAME_TIME:g} s (1000 to 1 fps), got {frame_time:g}")
    # --- rows ---
    rows: list[list[float]] = []
    for k in range(i, len(lines)):
        text = lines[k].strip()
        if not text:
            continue
        parts = text.split()
        if len(parts) != n_channels:
            raise BVHError(path, k + 1, f"expected {n_channels} values on frame row {len(rows) + 1} "
                                        f"({J} joints' channels), got {len(parts)}")
        try:
            row = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise BVHError(path, k + 1, f"expected numbers on frame row {len(rows) + 1}, got {bad!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise BVHError(path, k + 1, f"expected finite numbers on frame row {len(rows) + 1}, got nan/inf")
        rows.append(row)
    if len(rows) != n_frames:
        raise BVHError(path, frames_line, f"expected {n_frames} frame rows as the Frames header says, "
                                          f"got {len(rows)} (truncated or extra rows?)")
    data = torch.from_numpy(np.asarray(rows, dtype=np.float64))  # [T, C]
    root_positions = data[:, root_cols].clone()  # [T, 3]
    euler = torch.zeros(n_frames, J, 3, dtype=torch.float64)
    for j, cols in enumerate(rot_cols):
        if cols:
            euler[:, j, : len(cols)] = data[:, cols]
    off = torch.tensor(offsets, dtype=torch.float64)
    sites = {j: torch.tensor(v, dtype=torch.float64) for j, v in end_sites.items()}
    skeleton = Skeleton(tuple(names), tuple(parents), off, tuple(orders), sites, "y")
    if up is None:
        pts = torch.cat((skeleton.rest_positions(), skeleton.end_site_rest_positions()), dim=0)
        up = guess_up_axis(pts)
    if up != "y":
        skeleton = Skeleton(skeleton.joint_names, skeleton.parents, skeleton.offsets, skeleton.rotation_orders,
                            skeleton.end_sites, up)
    return Motion(skeleton, root_positions, euler, float(frame_time), name=path.stem, loop=False)


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def save_bvh(motion: Motion, path: str | os.PathLike) -> Path:
    """Write a motion as BVH: same hierarchy and rotation channel orders, values with ``%.6f``.

    A torch shell over :func:`torchsil.runtime.bvh.write_bvh` (the numpy core the torch-free runtime writes
    with). The root gets ``Xposition Yposition Zposition`` then its rotation channels; other joints their
    rotation channels (``CHANNELS 0`` for none). The file is written to a temporary file beside ``path`` and
    renamed over it (:mod:`torchsil.runtime.atomic`), so a failure or an interrupt never leaves a half-written
    file. ``load_bvh(save_bvh(m, p))`` gives back the hierarchy and the angles to the printed precision (1e-6).

    Args:
        motion: the motion to write; its frame time must lie in [0.001, 1] s (1000 to 1 fps).
        path: the destination ``.bvh`` file (its folder must exist).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    if not isinstance(motion, Motion):
        raise TypeError(f"'motion' must be a torchsil Motion, got {type(motion).__name__} instead")
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"'path' must be a str or os.PathLike, got {type(path).__name__} instead")
    return write_bvh(path, hierarchy_of(motion.skeleton), motion.root_positions.detach().cpu().double().numpy(),
                     motion.euler_deg.detach().cpu().double().numpy(), motion.frame_time, name=motion.name)


def hierarchy_of(skeleton: Skeleton) -> BVHHierarchy:
    """A :class:`~torchsil.mocap.skeleton.Skeleton` as the numpy :class:`~torchsil.runtime.bvh.BVHHierarchy`."""
    return BVHHierarchy(skeleton.joint_names, skeleton.parents, skeleton.offsets.detach().cpu().double().numpy(),
                        skeleton.rotation_orders,
                        {j: o.detach().cpu().double().numpy() for j, o in skeleton.end_sites.items()}, skeleton.up)
