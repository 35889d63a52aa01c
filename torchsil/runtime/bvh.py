"""The BVH writer's numpy core: a hierarchy and motion columns from numpy arrays, written atomically (no torch).

:func:`torchsil.mocap.bvh.save_bvh` is its torch shell (a :class:`~torchsil.mocap.motion.Motion` in); the ONNX
path of ``torchsil track`` writes through here directly, with the skeleton from ``meta.json``
(:meth:`BVHHierarchy.from_codec_json`). Reading stays in :mod:`torchsil.mocap.bvh`.

Layout written: ``HIERARCHY`` depth first, tab-indented, offsets ``%.6f``; the root gets
``Xposition Yposition Zposition`` then its rotation channels, other joints their rotation channels
(``CHANNELS 0`` for none); ``Frame Time`` with ``%.10g``; one row per frame, values ``%.6f``, LF line ends.

Frame Time bounds: :data:`MIN_FRAME_TIME` to :data:`MAX_FRAME_TIME` seconds (1000 fps to 1 fps), for reading and
writing alike.

Example:
    >>> import numpy as np
    >>> h = BVHHierarchy(("hips", "knee"), (-1, 0), np.array([[0.0, 0, 0], [0, -1, 0]]), ("ZXY", "X"),
    ...                  {1: np.array([0.0, -1, 0])})
    >>> text = bvh_text(h, np.zeros((2, 3)), np.zeros((2, 2, 3)), 1 / 30)
    >>> text.splitlines()[-3]
    'Frame Time: 0.03333333333'
    >>> text.splitlines()[-1]
    '0.000000 0.000000 0.000000 0.000000 0.000000 0.000000 0.000000'
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from torchsil.runtime.atomic import write_text

__all__ = ["BVHHierarchy", "bvh_text", "write_bvh", "check_frame_time", "MIN_FRAME_TIME", "MAX_FRAME_TIME"]

MIN_FRAME_TIME = 1e-3  # seconds: 1000 fps
MAX_FRAME_TIME = 1.0  # seconds: 1 fps


def check_frame_time(frame_time: float, what: str = "'frame_time'") -> float:
    """``frame_time`` as a float in [MIN_FRAME_TIME, MAX_FRAME_TIME] seconds, else ValueError naming ``what``."""
    try:
        v = float(frame_time)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number of seconds, got {frame_time!r} instead") from None
    if not (math.isfinite(v) and MIN_FRAME_TIME <= v <= MAX_FRAME_TIME):
        raise ValueError(f"{what} must be between {MIN_FRAME_TIME:g} and {MAX_FRAME_TIME:g} s "
                         f"(1000 to 1 fps), got {v:g} instead")
    return v


@dataclass(frozen=True)
class BVHHierarchy:
    """A skeleton as the BVH writer needs it (numpy; the fields of :class:`torchsil.mocap.skeleton.Skeleton`).

    Attributes:
        joint_names: J names, the root first.
        parents: J parent indices (-1 for the root, a parent before its children).
        offsets: ``[J, 3]`` float64 offsets from the parent.
        rotation_orders: J strings of rotation channel letters (``"ZXY"``, ``"X"``, ``""``).
        end_sites: joint index → ``[3]`` End Site offset.
        up: ``"y"`` or ``"z"`` (not written: BVH has no field for it; kept for callers).
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    rotation_orders: tuple[str, ...]
    end_sites: Mapping[int, np.ndarray] = field(default_factory=dict)
    up: str = "y"

    def __post_init__(self) -> None:
        J = len(self.joint_names)
        off = np.asarray(self.offsets, dtype=np.float64)
        if off.shape != (J, 3):
            raise ValueError(f"'offsets' must have shape [{J}, 3], got {list(off.shape)} instead")
        if len(self.parents) != J or len(self.rotation_orders) != J:
            raise ValueError(f"'parents' and 'rotation_orders' must have {J} entries (one per joint), got "
                             f"{len(self.parents)} and {len(self.rotation_orders)} instead")
        if J == 0 or self.parents[0] != -1 or any(not (0 <= p < j) for j, p in enumerate(self.parents) if j):
            raise ValueError(f"'parents' must be -1 for the root and a smaller joint index otherwise, "
                             f"got {list(self.parents)} instead")
        bad = [o for o in self.rotation_orders if len(o) > 3 or any(c not in "XYZ" for c in o)]
        if bad:
            raise ValueError(f"'rotation_orders' must be 0-3 of the letters X, Y, Z, got {bad} instead")
        sites = {}
        for j, o in dict(self.end_sites).items():
            v = np.asarray(o, dtype=np.float64)
            if not (0 <= int(j) < J) or v.shape != (3,):
                raise ValueError(f"'end_sites' must map joint indices in [0, {J}) to offsets [3], got {j}: "
                                 f"{list(v.shape)} instead")
            sites[int(j)] = v
        object.__setattr__(self, "offsets", off)
        object.__setattr__(self, "end_sites", sites)
        object.__setattr__(self, "joint_names", tuple(str(n) for n in self.joint_names))
        object.__setattr__(self, "parents", tuple(int(p) for p in self.parents))
        object.__setattr__(self, "rotation_orders", tuple(str(o) for o in self.rotation_orders))

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @classmethod
    def from_codec_json(cls, codec: Mapping) -> "BVHHierarchy":
        """The skeleton of ``meta.json``'s ``"codec"`` (:func:`torchsil.deploy.onnx_export.codec_to_json`).

        Raises:
            ValueError: a key is missing or a field has the wrong type or shape (the message names it).
        """
        try:
            sk = codec["skeleton"]
            return cls(tuple(sk["joint_names"]), tuple(int(p) for p in sk["parents"]), np.asarray(sk["offsets"]),
                       tuple(o.upper() for o in sk["rotation_orders"]),
                       {int(j): np.asarray(o) for j, o in sk["end_sites"].items()}, str(sk["up"]).lower())
        except KeyError as e:
            raise ValueError(f"the codec's skeleton lacks the key {e}") from None
        except (TypeError, AttributeError) as e:
            raise ValueError(f"the codec's skeleton has a field of the wrong type ({e})") from None


def _check_names(names: Sequence[str]) -> None:
    bad = [n for n in names if not n.strip() or any(c in n for c in "{}\n\r")]
    if bad:
        raise ValueError(f"'motion' joint names must be non-blank without braces or newlines to be saved, got {bad}")


def bvh_text(hierarchy: BVHHierarchy, root_positions, euler_deg, frame_time: float, *, name: str = "motion") -> str:
    """The BVH file's text.

    Args:
        hierarchy: the skeleton.
        root_positions: ``[T, 3]`` root positions (x, y, z).
        euler_deg: ``[T, J, 3]`` each joint's rotation channel values in its order, zero-padded (only the first
            ``len(rotation_orders[j])`` are written).
        frame_time: seconds per frame (:func:`check_frame_time`).
        name: the motion's name, for messages.

    Raises:
        ValueError: wrong shapes, a Frame Time out of bounds, nan/inf values, unwritable joint names.
    """
    sk = hierarchy
    _check_names(sk.joint_names)
    frame_time = check_frame_time(frame_time, "'frame_time'")
    root = np.asarray(root_positions, dtype=np.float64)
    eul = np.asarray(euler_deg, dtype=np.float64)
    J = sk.num_joints
    if root.ndim != 2 or root.shape[1] != 3 or root.shape[0] < 1:
        raise ValueError(f"'root_positions' must have shape [T, 3] with T >= 1, got {list(root.shape)} instead")
    if eul.shape != (root.shape[0], J, 3):
        raise ValueError(f"'euler_deg' must have shape [{root.shape[0]}, {J}, 3], got {list(eul.shape)} instead")
    out: list[str] = ["HIERARCHY"]
    children: dict[int, list[int]] = {j: [] for j in range(J)}
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[p].append(j)
    offsets = sk.offsets.tolist()
    sites = {j: o.tolist() for j, o in sk.end_sites.items()}

    def fmt3(v: list[float]) -> str:
        return " ".join(f"{x:.6f}" for x in v)

    order: list[int] = []  # joints in the order the HIERARCHY lists them (depth first): the MOTION column order

    def write(j: int, depth: int) -> None:
        order.append(j)
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {sk.joint_names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {fmt3(offsets[j])}")
        rot = [f"{a}rotation" for a in sk.rotation_orders[j]]
        chans = (["Xposition", "Yposition", "Zposition"] if j == 0 else []) + rot
        out.append(f"{ind}\tCHANNELS {len(chans)}" + "".join(f" {c}" for c in chans))
        for c in children[j]:
            write(c, depth + 1)
        if j in sites:
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET {fmt3(sites[j])}")
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    write(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {root.shape[0]}")
    out.append(f"Frame Time: {frame_time:.10g}")
    cols = [root] + [eul[:, j, : len(sk.rotation_orders[j])] for j in order if sk.rotation_orders[j]]
    table = np.concatenate(cols, axis=1)  # [T, C]
    if not np.isfinite(table).all():
        raise ValueError(f"'motion' must hold finite root positions and angles to be saved, got nan/inf in {name!r}")
    for row in table:
        out.append(" ".join(f"{v:.6f}" for v in row))
    return "\n".join(out) + "\n"


def write_bvh(path: str | os.PathLike, hierarchy: BVHHierarchy, root_positions, euler_deg, frame_time: float, *,
              name: str = "motion") -> Path:
    """Write a BVH file atomically (:mod:`torchsil.runtime.atomic`); arguments as :func:`bvh_text`.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"'path' must be a str or os.PathLike, got {type(path).__name__} instead")
    text = bvh_text(hierarchy, root_positions, euler_deg, frame_time, name=name)
    return write_text(path, text)
