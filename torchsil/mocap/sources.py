"""Where motions come from: DeepMimic clip names, DeepMimic .txt files and BVH files, by one spec string.

A spec is a path or a DeepMimic clip name, optionally followed by ``:xN`` to repeat a looping clip N times with
the root carried on (``walker/turn_left0:x12`` walks twelve cycles of a left turn: a full circle), and then by
``:turnD`` to make the motion turn D degrees per second (:meth:`torchsil.mocap.motion.Motion.turned`;
``walk.bvh:turn90`` walks a straight-line capture along a curve, so that a validation or test walk covers every
heading).
"""
from __future__ import annotations

import math
import re
from pathlib import Path

from torchsil.mocap.bvh import load_bvh
from torchsil.mocap.deepmimic import default_clips, load_deepmimic
from torchsil.mocap.motion import Motion
from torchsil.mocap.rotations import euler_to_matrix, matrix_to_euler_continuous
from torchsil.mocap.skeleton import Skeleton
from torchsil.runtime.conventions import MAX_MOTION_FRAMES

__all__ = ["load_motion", "parse_spec", "parse_turn", "align_to_skeleton", "resampled_frames", "check_motion_frames",
           "MIN_FPS", "MAX_FPS", "MAX_RESAMPLED_FRAMES", "MIN_MOTION_FRAMES"]

MIN_FPS, MAX_FPS = 1.0, 1000.0  # the rates a motion may be resampled to
MAX_RESAMPLED_FRAMES = MAX_MOTION_FRAMES  # frames one motion may have (torchsil.runtime.conventions; kept by this name)
#: frames a training, validation or test motion needs at the training rate: the dynamics (paper eq. 2) predict
#: x_t from x_{t-1} and x_{t-2}, so a motion of fewer than 3 frames gives no training triple, no dynamics residual
#: for the scores' noise scales (validation) and no tracked frame (test)
MIN_MOTION_FRAMES = 3

_REPEAT = re.compile(r"^(?P<src>.+?):x(?P<n>\d+)$")
_TURN = re.compile(r"^(?P<rest>.+?):turn(?P<deg>[-+]?(\d+(\.\d*)?|\.\d+))$")
MAX_TURN_DEG_PER_S = 3600.0  # ten turns a second: past any human turn, and far past what 30 fps can sample


def parse_turn(spec: str) -> tuple[str, float]:
    """``"walk.bvh:x2:turn45"`` → ``("walk.bvh:x2", 45.0)``; no ``:turnD`` suffix → 0.

    Raises:
        ValueError: an empty spec, or a turn rate whose magnitude exceeds ``MAX_TURN_DEG_PER_S``.

    Example:
        >>> parse_turn("walker/0walk_forward:x4:turn-30"), parse_turn("walk.bvh")
        (('walker/0walk_forward:x4', -30.0), ('walk.bvh', 0.0))
    """
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"a motion spec must be a non-empty string (path or clip name), got {spec!r} instead")
    m = _TURN.match(spec)
    if not m:
        return spec, 0.0
    deg = float(m["deg"])
    if abs(deg) > MAX_TURN_DEG_PER_S:
        raise ValueError(f"motion spec {spec!r}: the turn rate after ':turn' must be at most {MAX_TURN_DEG_PER_S:g} "
                         f"degrees per second in magnitude, got {deg:g}")
    return m["rest"], deg


def parse_spec(spec: str) -> tuple[str, int]:
    """``"walker/turn_left0:x12"`` → ``("walker/turn_left0", 12)``; no suffix → repeat 1 (a ``:turnD`` suffix,
    :func:`parse_turn`, is dropped first).

    Raises:
        ValueError: an empty spec, or a repeat count below 1 or above ``MAX_MOTION_FRAMES`` (every cycle adds at
            least one frame, so a larger count can never fit; the exact frame count is checked on loading).
    """
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"a motion spec must be a non-empty string (path or clip name), got {spec!r} instead")
    spec, _ = parse_turn(spec)
    m = _REPEAT.match(spec)
    if m:
        n = int(m["n"])
        if n < 1:
            raise ValueError(f"motion spec {spec!r}: the repeat count after ':x' must be >= 1")
        if n > MAX_MOTION_FRAMES:
            raise ValueError(f"motion spec {spec!r}: the repeat count after ':x' must be at most "
                             f"MAX_MOTION_FRAMES = {MAX_MOTION_FRAMES}, got {n}")
        return m["src"], n
    return spec, 1


def load_motion(spec: str, *, fps: float | None = 30.0) -> Motion:
    """Load one motion from a spec, resampled to ``fps`` (None keeps the file's rate).

    Args:
        spec: a path or clip name, ``:xN`` to repeat (:func:`parse_spec`), ``:turnD`` to turn D degrees per
            second (:func:`parse_turn`, applied after the repeat and before the resampling).
        fps: in [MIN_FPS, MAX_FPS] = [1, 1000]; the resampled motion may have at most
            :data:`MAX_RESAMPLED_FRAMES` frames (checked before anything is allocated).

    Raises:
        FileNotFoundError: a path that does not exist and is not a DeepMimic clip name.
        IsADirectoryError: the path is a folder.
        ValueError: ``fps`` out of bounds, or a resampled motion longer than the cap.
    """
    if fps is not None:
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not MIN_FPS <= fps <= MAX_FPS:
            raise ValueError(f"'fps' must be a number between {MIN_FPS:g} and {MAX_FPS:g}, got {fps!r} instead")
    src, repeat = parse_spec(spec)
    _, turn = parse_turn(spec)
    path = Path(src)
    if path.suffix.lower() == ".bvh":
        if path.is_dir():
            raise IsADirectoryError(f"motion spec {spec!r}: {path} is a folder, not a BVH file")
        if not path.is_file():
            raise FileNotFoundError(f"motion spec {spec!r}: no BVH file at {path}")
        motion = load_bvh(path)
        if repeat > 1:
            motion = motion.repeat(repeat)  # checks the frame cap before building the cycles
    elif path.suffix.lower() == ".txt" and path.is_file():
        motion = load_deepmimic(path, repeat=repeat)
    elif src in default_clips():
        motion = load_deepmimic(src, repeat=repeat)
    else:
        raise FileNotFoundError(
            f"motion spec {spec!r} is neither a .bvh/.txt file nor a DeepMimic clip; clips: {default_clips()}")
    if turn:
        motion = motion.turned(turn)
    if fps is not None and abs(motion.fps - fps) > 1e-6:
        n_new = resampled_frames(motion, fps)
        if n_new > MAX_RESAMPLED_FRAMES:
            raise ValueError(f"motion spec {spec!r}: {motion.duration:g} s at {fps:g} fps would be {n_new} frames, "
                             f"more than the {MAX_RESAMPLED_FRAMES} allowed")
        motion = motion.resample(fps)
    return motion


def resampled_frames(motion: Motion, fps: float | None) -> int:
    """The frame count of ``motion`` resampled to ``fps`` (as :meth:`Motion.resample`; None: its own), computed
    without resampling.

    Example:
        >>> import torch
        >>> from torchsil.mocap.skeleton import Skeleton
        >>> sk = Skeleton(["hips"], [-1], torch.zeros(1, 3), ["ZXY"], {}, "y")
        >>> m = Motion(sk, torch.zeros(31, 3), torch.zeros(31, 1, 3), 1 / 30)  # 1 s at 30 fps
        >>> resampled_frames(m, 1.0), resampled_frames(m, 30.0), resampled_frames(m, None)
        (2, 31, 31)
    """
    if fps is None or abs(motion.fps - fps) <= 1e-6:
        return int(motion.num_frames)
    return int(math.floor(motion.duration * fps + 1e-6)) + 1


def check_motion_frames(motion: Motion, spec: str, fps: float | None, min_frames: int = MIN_MOTION_FRAMES) -> int:
    """The frame count of ``motion`` (loaded from ``spec``) at ``fps``, checked against
    [``min_frames``, :data:`MAX_RESAMPLED_FRAMES`].

    Raises:
        ValueError: too short or too long; the message names the spec (the file) and what it resolves to.
    """
    n = resampled_frames(motion, fps)
    rate = f" at {fps:g} fps" if fps is not None else ""
    if n < min_frames:
        raise ValueError(f"motion spec {spec!r} is too short: {motion.num_frames} frame(s) in the file, "
                         f"{motion.duration:g} s, so {n} frame(s){rate}; training needs at least {min_frames} "
                         f"(the dynamics, eq. 2, predict each frame from the two before): give a longer motion"
                         + (" or a higher --fps" if fps is not None and motion.num_frames >= min_frames else ""))
    if n > MAX_RESAMPLED_FRAMES:
        raise ValueError(f"motion spec {spec!r}: {motion.duration:g} s{rate} would be {n} frames, more than the "
                         f"{MAX_RESAMPLED_FRAMES} allowed")
    return n


def align_to_skeleton(motion: Motion, skeleton: Skeleton) -> Motion:
    """The same motion with its joints in ``skeleton``'s order (and rotation channel orders), so that motions from
    files that list one hierarchy in different orders (GAMES-105 does) share one :class:`PoseCodec`.

    Offsets stay the motion's own (another subject's bone lengths render as that subject); only the joint order
    and, where a joint's channel order differs, its Euler angles (re-expressed in ``skeleton``'s order) change.

    Raises:
        ValueError: the joint names or the hierarchy (parent of each joint, by name) differ; the message lists
            the first differences.
    """
    src = motion.skeleton
    if src.joint_names == skeleton.joint_names and src.rotation_orders == skeleton.rotation_orders:
        return motion
    a, b = set(src.joint_names), set(skeleton.joint_names)
    if a != b:
        raise ValueError(f"motion '{motion.name}' has joints {sorted(a - b)[:5]} that the first training motion "
                         f"lacks and lacks {sorted(b - a)[:5]}; all motions must share one skeleton")
    perm = [src.joint_names.index(n) for n in skeleton.joint_names]  # new index -> old index
    def parent_name(sk: Skeleton, j: int) -> str | None:
        return sk.joint_names[sk.parents[j]] if sk.parents[j] >= 0 else None
    wrong = [n for j, n in enumerate(skeleton.joint_names) if parent_name(src, perm[j]) != parent_name(skeleton, j)]
    if wrong:
        raise ValueError(f"motion '{motion.name}' has another hierarchy than the first training motion "
                         f"(joints with another parent: {wrong[:5]}); all motions must share one skeleton")
    old_to_new = {old: new for new, old in enumerate(perm)}
    offsets = src.offsets[perm]
    sites = {old_to_new[j]: o for j, o in src.end_sites.items()}
    euler = motion.euler_deg[:, perm].clone()
    for j in range(len(perm)):
        o_src, o_dst = src.rotation_orders[perm[j]], skeleton.rotation_orders[j]
        if o_src != o_dst:
            if len(o_dst) != 3:
                raise ValueError(f"motion '{motion.name}': joint '{skeleton.joint_names[j]}' has channels "
                                 f"'{o_src}', the first training motion '{o_dst}'; cannot re-express")
            R = euler_to_matrix(euler[:, j, : len(o_src)], o_src)
            euler[:, j] = matrix_to_euler_continuous(R, o_dst)
    sk = Skeleton(skeleton.joint_names, skeleton.parents, offsets, skeleton.rotation_orders, sites, src.up)
    return Motion(sk, motion.root_positions, euler, motion.frame_time, motion.name, motion.loop)
