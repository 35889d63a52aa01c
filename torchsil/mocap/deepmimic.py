"""The DeepMimic humanoid clips shipped with ``pybullet_data``, as :class:`~torchsil.mocap.motion.Motion`.

Clip format (``data/motions/humanoid3d_*.txt`` and ``data/motions/walker/*.txt``): JSON
``{"Loop": "wrap" | "none", "Frames": [[44 numbers], ...]}``; per frame: the frame's duration (s), root
position xyz (m), root quaternion (w, x, y, z), then chest (4), neck (4), right hip (4), right knee (1 angle,
rad), right ankle (4), right shoulder (4), right elbow (1), left hip (4), left knee (1), left ankle (4), left
shoulder (4), left elbow (1). Joint quaternions are local to the parent; Y is up, x forward, z to the right.

Skeleton: the joint origins of ``pybullet_data/humanoid/humanoid.urdf`` at DeepMimic's scale 0.25, in the
frame order above. End sites from the link geometry: the head top (neck sphere), the hands (wrist sphere's
far side) and the feet (front bottom edge of the foot box).

Euler orders (3 angles per joint, as the pose vector of Agarwal & Triggs 2004 §4):

- knees and elbows are revolute about their local z axis: order ``"Z"``;
- other spherical joints use ``"XYZ"``: the limb's long axis y (twist, the smallest range) in the middle, so a
  gimbal lock needs a 90° twist; x (abduction) outermost, z (flexion, the knees' and elbows' axis) innermost;
- the root uses ``"YXZ"``: heading about the vertical first, then roll, then pitch, so lying face down or up
  and crawling (pitch ±90°) stay away from the lock, which needs a 90° sideways roll.

Measured over all 20 humanoid clips (1810 frames), the share of frames within 20° of the lock
(|middle angle| > 70°): root 0.0% with YXZ (YZX 12.9%, ZYX 3.1%); shoulders 0.9% / 0.5% with XYZ
(ZYX 6.5% / 7.0%, ZXY 3.4% / 3.0%); every other joint 0.0% (ZYX: neck 0.4%; XZY or YZX: hips 10-17%).

Quaternions are turned into Euler angles continuously in time (:func:`torchsil.mocap.rotations.matrix_to_euler_continuous`).
Clips whose frame durations vary (``humanoid3d_roll``) are resampled (slerp) to a uniform grid at their
median frame duration; DeepMimic ignores the last frame's duration (it is the end of the cycle), so do we.
"""
from __future__ import annotations

import json
import math
import os
import xml.etree.ElementTree as ET
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from torchsil._checks import check_param
from torchsil.mocap.motion import Motion
from torchsil.mocap.rotations import matrix_to_euler_continuous, quat_slerp, quat_to_matrix
from torchsil.mocap.skeleton import Skeleton
from torchsil.runtime.conventions import MAX_MOTION_FRAMES

__all__ = ["JOINTS", "SCALE", "ROTATION_ORDERS", "humanoid_skeleton", "load_deepmimic", "default_clips",
           "motions_dir"]

SCALE = 0.25  # DeepMimic loads humanoid.urdf with globalScaling = 0.25
# (name in humanoid.urdf, parent index, DOF) in the order of the clips' frame vectors
JOINTS: tuple[tuple[str, int, int], ...] = (
    ("root", -1, 4),
    ("chest", 0, 4),
    ("neck", 1, 4),
    ("right_hip", 0, 4),
    ("right_knee", 3, 1),
    ("right_ankle", 4, 4),
    ("right_shoulder", 1, 4),
    ("right_elbow", 6, 1),
    ("left_hip", 0, 4),
    ("left_knee", 8, 1),
    ("left_ankle", 9, 4),
    ("left_shoulder", 1, 4),
    ("left_elbow", 11, 1),
)
ROTATION_ORDERS = tuple("YXZ" if p < 0 else ("Z" if dof == 1 else "XYZ") for _, p, dof in JOINTS)
_FRAME_SIZE = 1 + 3 + sum(JOINTS[j][2] for j in range(len(JOINTS)))  # 44


def _data_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


def motions_dir() -> Path:
    """``pybullet_data/data/motions``, where the DeepMimic clips live."""
    return _data_path() / "data" / "motions"


def _xyz(elem: ET.Element | None, what: str) -> np.ndarray:
    if elem is None or "xyz" not in elem.attrib:
        raise ValueError(f"humanoid.urdf: expected an <origin xyz=...> for {what}")
    return np.array([float(v) for v in elem.attrib["xyz"].split()], dtype=np.float64)


@lru_cache(maxsize=4)
def _skeleton_cached(urdf: str, scale: float) -> Skeleton:
    # the shipped file ends with a stray NUL byte, which a strict XML parser rejects
    root = ET.fromstring(Path(urdf).read_bytes().replace(b"\x00", b""))
    joints = {j.attrib["name"]: j for j in root.findall("joint")}
    links = {l.attrib["name"]: l for l in root.findall("link")}
    names = [n for n, _, _ in JOINTS]
    offsets = np.zeros((len(JOINTS), 3))
    for j, (name, parent, _) in enumerate(JOINTS):
        if parent < 0:
            continue  # the root's offset is replaced by the clip's root position
        if name not in joints:
            raise ValueError(f"{urdf}: expected a <joint name={name!r}>, found {sorted(joints)}")
        offsets[j] = _xyz(joints[name].find("origin"), f"joint {name!r}")

    def shape(link: str) -> tuple[np.ndarray, ET.Element]:
        col = links[link].find("collision")
        geom = col.find("geometry")
        return _xyz(col.find("origin"), f"collision of link {link!r}"), geom[0]

    sites: dict[int, np.ndarray] = {}
    # head top: centre of the neck link's sphere plus its radius, straight up
    centre, geom = shape("neck")
    sites[names.index("neck")] = centre + np.array([0.0, float(geom.attrib["radius"]), 0.0])
    for side in ("right", "left"):
        # hand: the wrist (fixed joint) plus the wrist sphere's radius, along the forearm (-y)
        wrist = _xyz(joints[f"{side}_wrist"].find("origin"), f"joint '{side}_wrist'")
        _, geom = shape(f"{side}_wrist")
        sites[names.index(f"{side}_elbow")] = wrist + np.array([0.0, -float(geom.attrib["radius"]), 0.0])
        # foot: the box's front (+x) bottom (-y) edge, centred across
        centre, geom = shape(f"{side}_ankle")
        size = np.array([float(v) for v in geom.attrib["size"].split()])
        sites[names.index(f"{side}_ankle")] = centre + np.array([size[0] / 2, -size[1] / 2, 0.0])
    return Skeleton(tuple(names), tuple(p for _, p, _ in JOINTS),
                    torch.tensor(offsets * scale, dtype=torch.float64), ROTATION_ORDERS,
                    {j: torch.tensor(v * scale, dtype=torch.float64) for j, v in sites.items()}, "y")


def humanoid_skeleton() -> Skeleton:
    """The DeepMimic humanoid: 13 joints from ``humanoid.urdf`` at scale 0.25 (metres, Y-up).

    Returns:
        the skeleton, joints in clip order (:data:`JOINTS`), orders :data:`ROTATION_ORDERS`, end sites at
        the head top (neck), hands (elbows) and toes (ankles). Standing height ≈ 1.62 m.
    """
    sk = _skeleton_cached(str(_data_path() / "humanoid" / "humanoid.urdf"), SCALE)
    # a fresh copy each time: the cached tensors must not be shared with callers who might edit them
    return Skeleton(sk.joint_names, sk.parents, sk.offsets.clone(), sk.rotation_orders,
                    {j: o.clone() for j, o in sk.end_sites.items()}, sk.up)


def default_clips() -> list[str]:
    """Names of all humanoid DeepMimic clips shipped with pybullet (``"humanoid3d_walk"``, ``"walker/turn_left0"``, ...).

    Clips of other characters (``laikago_walk``) are left out.
    """
    base = motions_dir()
    names = []
    for p in sorted(base.glob("*.txt")) + sorted((base / "walker").glob("*.txt")):
        try:
            frames = json.loads(p.read_text())["Frames"]
        except (ValueError, KeyError, TypeError):
            continue
        if frames and len(frames[0]) == _FRAME_SIZE:
            names.append(p.relative_to(base).with_suffix("").as_posix())
    return names


def _resolve(path_or_name: str | os.PathLike) -> Path:
    p = Path(path_or_name)
    if p.is_file():
        return p
    if isinstance(path_or_name, str):
        cand = motions_dir() / (path_or_name if path_or_name.endswith(".txt") else path_or_name + ".txt")
        if cand.is_file():
            return cand
    raise FileNotFoundError(
        f"'path_or_name' must be a DeepMimic clip file or one of {default_clips()}, got {str(path_or_name)!r}")


def _uniform(times: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform sample times on [0, times[-1]] at step dt -> (times, left index, weight)."""
    n = int(math.floor(times[-1] / dt + 1e-6)) + 1
    t = np.arange(n) * dt
    i0 = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    u = np.clip((t - times[i0]) / (times[i0 + 1] - times[i0]), 0.0, 1.0)
    return t, i0, u


def load_deepmimic(path_or_name: str | os.PathLike, repeat: int = 1) -> Motion:
    """Load a DeepMimic humanoid clip as a Motion (float64, metres, Y-up, degrees).

    Args:
        path_or_name: a clip file, or a name from :func:`default_clips` (``"humanoid3d_walk"``,
            ``"walker/turn_left0"``).
        repeat: number of cycles (:meth:`torchsil.mocap.motion.Motion.repeat`); more than 1 only for looping clips,
            and the result may have at most :data:`torchsil.runtime.conventions.MAX_MOTION_FRAMES` frames.

    Returns:
        the motion on :func:`humanoid_skeleton`, ``loop`` from the clip's ``"Loop"`` field, ``name`` the clip name.

    Raises:
        FileNotFoundError: no such clip.
        ValueError: a malformed clip (naming the file and the frame), ``repeat > 1`` on a non-looping clip, or a
            ``repeat`` whose result would exceed ``MAX_MOTION_FRAMES`` (checked before the cycles are built).

    Shape:
        root_positions ``[T, 3]``, euler_deg ``[T, 13, 3]``.
    """
    # every cycle adds at least one frame, so a count above the cap is refused before the file is read
    check_param("repeat", repeat, kind=int, low=1, high=MAX_MOTION_FRAMES)
    path = _resolve(path_or_name).resolve()
    try:
        doc = json.loads(path.read_text())
        frames_list = doc["Frames"]
        loop_field = doc.get("Loop", "none")
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: expected DeepMimic JSON with 'Frames' (and 'Loop'), got an error: {e}") from None
    if loop_field not in ("wrap", "none"):
        raise ValueError(f"{path}: expected 'Loop' to be 'wrap' or 'none', got {loop_field!r}")
    if not isinstance(frames_list, list) or len(frames_list) < 2:
        raise ValueError(f"{path}: expected at least 2 frames, got {len(frames_list) if isinstance(frames_list, list) else frames_list!r}")
    for k, fr in enumerate(frames_list):
        if not isinstance(fr, list) or len(fr) != _FRAME_SIZE:
            n = len(fr) if isinstance(fr, list) else type(fr).__name__
            raise ValueError(f"{path}: frame {k}: expected {_FRAME_SIZE} numbers (humanoid clip), got {n}")
    A = np.asarray(frames_list, dtype=np.float64)  # [T, 44]
    if not np.isfinite(A).all():
        raise ValueError(f"{path}: expected finite numbers, got nan/inf in frame {int(np.where(~np.isfinite(A))[0][0])}")
    durations = A[:-1, 0]
    if (durations <= 0).any():
        raise ValueError(f"{path}: frame {int(np.argmax(durations <= 0))}: expected a positive frame duration")
    dt = float(np.median(durations))
    root = torch.from_numpy(A[:, 1:4].copy())  # [T, 3]
    quats, angles = [], []
    col = 4
    for _, _, dof in JOINTS:
        if dof == 4:
            quats.append(torch.from_numpy(A[:, col:col + 4].copy()))
        else:
            angles.append(torch.from_numpy(A[:, col].copy()))
        col += dof
    q = torch.stack(quats, dim=1)  # [T, 9, 4]
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    ang = torch.stack(angles, dim=1)  # [T, 4] radians
    if np.abs(durations - dt).max() > 1e-6 * dt:
        times = np.concatenate(([0.0], np.cumsum(durations)))
        _, i0, u = _uniform(times, dt)
        i0, u = torch.from_numpy(i0), torch.from_numpy(u)
        root = torch.lerp(root[i0], root[i0 + 1], u[:, None])
        ang = torch.lerp(ang[i0], ang[i0 + 1], u[:, None])
        q = quat_slerp(q[i0], q[i0 + 1], u[:, None].expand(-1, q.shape[1]))
    T = root.shape[0]
    euler = torch.zeros(T, len(JOINTS), 3, dtype=torch.float64)
    R = quat_to_matrix(q)  # [T, 9, 3, 3]
    spherical = [j for j, (_, _, dof) in enumerate(JOINTS) if dof == 4]
    revolute = [j for j, (_, _, dof) in enumerate(JOINTS) if dof == 1]
    for order in sorted(set(ROTATION_ORDERS[j] for j in spherical)):
        cols = [k for k, j in enumerate(spherical) if ROTATION_ORDERS[j] == order]
        euler[:, [spherical[k] for k in cols]] = matrix_to_euler_continuous(R[:, cols], order)
    euler[:, revolute, 0] = torch.rad2deg(ang)
    base, real = motions_dir().resolve(), path.resolve()  # both resolved: the package dir may sit behind a symlink
    name = real.relative_to(base).with_suffix("").as_posix() if base in real.parents else path.stem
    motion = Motion(humanoid_skeleton(), root, euler, dt, name=name, loop=loop_field == "wrap")
    if repeat > 1:
        if not motion.loop:
            raise ValueError(f"'repeat' must be 1 for clip {name!r}, which does not loop (\"Loop\": \"none\"), got {repeat}")
        n_frames = repeat * (motion.num_frames - 1) + 1
        if n_frames > MAX_MOTION_FRAMES:
            raise ValueError(f"'repeat' = {repeat} cycles of clip {name!r} ({motion.num_frames} frames) would be "
                             f"{n_frames} frames, more than MAX_MOTION_FRAMES = {MAX_MOTION_FRAMES}")
        motion = motion.repeat(repeat)
    return motion
