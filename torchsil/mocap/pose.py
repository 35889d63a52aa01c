"""Pose vectors: the regression target x of the paper (§4) and its error measure (eq. 5).

A pose vector holds, in this order:

* ``heading_scale·(cos θ, sin θ)``: the root's heading θ about the vertical axis, *relative to the camera*
  (θ = body heading − camera azimuth, see :mod:`torchsil.render.camera`). The pair is scaled by 180/π so that a degree
  of turning weighs like a degree of joint angle (METHOD.md §8); θ is recovered with ``atan2``.
* the root's remaining tilt (the swing left after removing the heading, R_root = R_up(θ)·tilt) as the two
  horizontal components of its rotation vector, in degrees;
* the Euler angles (degrees, the skeleton's own channel order) of the selected joints, unwrapped over time.

The default joint selection drops fingers, thumbs, toes and hand tips by name, and channels whose range over the
training motions is under ``min_range_deg`` (constant channels, e.g. CMU's LHipJoint or the unused axes of
DeepMimic's 1-angle knees): what is left is what a silhouette can inform.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Sequence

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape
from torchsil.mocap.motion import Motion
from torchsil.mocap.rotations import euler_to_matrix, heading_tilt, matrix_to_axis_angle, unwrap_degrees
from torchsil.mocap.skeleton import Skeleton
from torchsil.runtime.conventions import horizontal_axes
from torchsil.runtime.pose import PoseDecoder

__all__ = ["PoseCodec", "angle_error", "per_angle_error", "wrap_degrees", "DROPPED_JOINT_PATTERN", "other_side"]

#: joints the default selection never keeps: fingers, thumbs, toes, hand/foot tips
def other_side(name: str) -> str:
    """The name of a joint's left/right counterpart (``LeftShoulder`` ↔ ``RightShoulder``, ``left_knee`` ↔
    ``right_knee``, ``lHand`` ↔ ``rHand``); a name with no side is its own counterpart.

    Example:
        >>> other_side("LeftUpLeg"), other_side("r_elbow"), other_side("Spine")
        ('RightUpLeg', 'l_elbow', 'Spine')
    """
    for a, b in (("left", "right"), ("Left", "Right"), ("LEFT", "RIGHT")):
        if a in name:
            return name.replace(a, b)
        if b in name:
            return name.replace(b, a)
    if len(name) > 1 and name[0] in "lLrR" and (name[1].isupper() or name[1] == "_"):
        return {"l": "r", "r": "l", "L": "R", "R": "L"}[name[0]] + name[1:]
    return name


DROPPED_JOINT_PATTERN = re.compile(r"finger|thumb|index|middle|ring|pinky|toe|_end|end_?site|hand_?tip", re.I)

HEADING_SCALE = 180.0 / math.pi


def wrap_degrees(a: Tensor) -> Tensor:
    """Wrap angles (degrees) into [-180, 180)."""
    return torch.remainder(a + 180.0, 360.0) - 180.0


@dataclass
class PoseCodec:
    """Maps a :class:`Motion` (+ camera azimuth) to pose vectors ``x [T, m]`` and back.

    Build one from training motions with :meth:`from_motions`; all motions must share one skeleton.

    Attributes:
        skeleton: the skeleton decoded poses live on.
        channels: the selected (joint index, channel index) pairs, in x order after the 4 root numbers.
        defaults: [J, 3] Euler values (degrees) used for unselected channels when decoding (training means).
        heading_scale: the scale of the (cos θ, sin θ) pair.
    """

    skeleton: Skeleton
    channels: tuple[tuple[int, int], ...]
    defaults: Tensor
    heading_scale: float = HEADING_SCALE
    _index: dict = field(init=False, repr=False, default_factory=dict)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_motions(cls, motions: Sequence[Motion], *, joints: Sequence[str] | None = None,
                     min_range_deg: float = 1.0, symmetric: bool = True) -> "PoseCodec":
        """Choose the pose channels from training motions.

        Args:
            motions: training motions on one skeleton.
            joints: joint names to keep (all their rotation channels that vary); default: every non-root
                joint not matching :data:`DROPPED_JOINT_PATTERN`.
            min_range_deg: a channel whose range over the training motions is below this is dropped.
            symmetric: also keep the left/right counterpart (:func:`other_side`, same axis) of every kept
                channel, so that the front/back mirror (:func:`torchsil.mocap.mirror.mirror_map`) maps pose
                vectors to pose vectors even when the training motions move one side only (a wave of the right
                arm).
        """
        if not motions:
            raise ValueError("'motions' must hold at least one Motion, got an empty sequence instead")
        check_param("min_range_deg", min_range_deg, low=0.0)
        skel = motions[0].skeleton
        for i, m in enumerate(motions):
            if m.skeleton.joint_names != skel.joint_names:
                raise ValueError(f"'motions[{i}]' has a different skeleton ({m.skeleton.num_joints} joints) "
                                 f"from motions[0] ({skel.num_joints} joints); a PoseCodec needs one skeleton")
        names = skel.joint_names
        if joints is None:
            chosen = [j for j in range(1, len(names)) if not DROPPED_JOINT_PATTERN.search(names[j])]
        else:
            unknown = [n for n in joints if n not in names]
            if unknown:
                raise ValueError(f"'joints' names {unknown} that are not in the skeleton; expected some of {list(names)}")
            chosen = sorted(names.index(n) for n in joints)
            if 0 in chosen:
                raise ValueError("'joints' must not include the root: its rotation is encoded as heading + tilt")
        angles = torch.cat([unwrap_degrees(m.euler_deg.to(torch.float64)) for m in motions])  # [T, J, 3]
        lo, hi = angles.amin(0), angles.amax(0)
        channels = []
        for j in chosen:
            for c in range(len(skel.rotation_orders[j])):
                if float(hi[j, c] - lo[j, c]) >= min_range_deg:
                    channels.append((j, c))
        if symmetric:
            kept = set(channels)
            for j, c in list(channels):
                o = names.index(other_side(names[j])) if other_side(names[j]) in names else j
                oc = skel.rotation_orders[o].find(skel.rotation_orders[j][c])
                if oc >= 0 and (o, oc) not in kept and o in chosen:
                    kept.add((o, oc))
            channels = sorted(kept)
        defaults = angles.mean(0)
        return cls(skeleton=skel, channels=tuple(channels), defaults=defaults)

    # ------------------------------------------------------------------ layout
    @property
    def dim(self) -> int:
        """m: the length of a pose vector."""
        return 4 + len(self.channels)

    @property
    def angle_names(self) -> tuple[str, ...]:
        """Names of the angles that :func:`per_angle_error` reports (heading first, then tilt, then joints)."""
        names = self.skeleton.joint_names
        return ("heading", "tilt_a", "tilt_b") + tuple(
            f"{names[j]}.{self.skeleton.rotation_orders[j][c]}" for j, c in self.channels)

    @property
    def num_angles(self) -> int:
        return self.dim - 1

    # ------------------------------------------------------------------ encode / decode
    def encode(self, motion: Motion, camera_azimuth_deg: float | Tensor = 0.0) -> Tensor:
        """Motion → pose vectors.

        Args:
            motion: on this codec's skeleton.
            camera_azimuth_deg: scalar or [T]: the camera's azimuth per frame (degrees).

        Returns:
            x (Tensor[T, m]) in float64, angles unwrapped over time.
        """
        self._check_skeleton(motion.skeleton, "motion")
        T = motion.num_frames
        euler = unwrap_degrees(motion.euler_deg.to(torch.float64))  # [T, J, 3]
        az = torch.as_tensor(camera_azimuth_deg, dtype=euler.dtype, device=euler.device)
        if az.ndim == 0:
            az = az.expand(T)
        check_shape(az, "camera_azimuth_deg", [T])
        R_root = euler_to_matrix(euler[:, 0, : len(self.skeleton.rotation_orders[0])], self.skeleton.rotation_orders[0])
        theta, tilt = heading_tilt(R_root, up=self.skeleton.up)  # [T], [T, 3, 3]
        rel = torch.deg2rad(unwrap_degrees(theta - az))
        a, b, _ = horizontal_axes(self.skeleton.up)
        tilt_vec = torch.rad2deg(matrix_to_axis_angle(tilt))  # [T, 3]
        root = torch.stack([self.heading_scale * torch.cos(rel), self.heading_scale * torch.sin(rel),
                            tilt_vec[:, a], tilt_vec[:, b]], dim=1)
        if self.channels:
            jj = torch.tensor([j for j, _ in self.channels], device=euler.device)
            cc = torch.tensor([c for _, c in self.channels], device=euler.device)
            joints = euler[:, jj, cc]
        else:
            joints = euler.new_zeros(T, 0)
        return torch.cat([root, joints], dim=1)

    def decoder(self) -> PoseDecoder:
        """The numpy decoder of this codec (:class:`torchsil.runtime.pose.PoseDecoder`): decoding lives there once."""
        sk = self.skeleton
        return PoseDecoder.from_fields(joint_names=sk.joint_names, rotation_orders=sk.rotation_orders, up=sk.up,
                                       channels=self.channels, defaults=self.defaults.detach().cpu().numpy(),
                                       heading_scale=self.heading_scale)

    def decode(self, x: Tensor, *, camera_azimuth_deg: float | Tensor = 0.0, frame_time: float = 1 / 30,
               root_positions: Tensor | None = None, name: str = "decoded") -> Motion:
        """Pose vectors → a Motion on the codec's skeleton (unselected channels at their training means).

        A torch shell over :meth:`torchsil.runtime.pose.PoseDecoder.euler` (decoding is not a hot path: x goes to
        the CPU once, the result comes back to x's device in float64).

        Args:
            x: Tensor[T, m] pose vectors.
            camera_azimuth_deg: scalar or [T]; added back to the relative heading.
            root_positions: Tensor[T, 3]; default: the origin (silhouettes carry no global position).
        """
        check_shape(x, "x", ["T", self.dim])
        T = x.shape[0]
        dev = x.device
        az = camera_azimuth_deg
        if isinstance(az, Tensor):
            if az.ndim != 0:
                check_shape(az, "camera_azimuth_deg", [T])
            az = az.detach().cpu().double().numpy()
        euler = self.decoder().euler(x.detach().cpu().double().numpy(), camera_azimuth_deg=az)
        euler = torch.from_numpy(euler).to(dev)
        if root_positions is None:
            root_positions = euler.new_zeros(T, 3)
        check_shape(root_positions, "root_positions", [T, 3])
        return Motion(skeleton=self.skeleton, root_positions=root_positions.to(euler), euler_deg=euler,
                      frame_time=float(frame_time), name=name)

    def angles(self, x: Tensor) -> Tensor:
        """Pose vectors → the angles the error measure compares: [..., m-1] (heading from atan2, degrees).

        A torch shell over :meth:`torchsil.runtime.pose.PoseDecoder.angles` (computed in float64, returned in x's
        dtype and on its device; not differentiable)."""
        check_shape(x, "x", ["*", self.dim])
        a = self.decoder().angles(x.detach().cpu().numpy())
        return torch.from_numpy(a).to(device=x.device, dtype=x.dtype if x.is_floating_point() else torch.float64)

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict:
        """Plain data for a checkpoint (see :mod:`torchsil.tracking.model_io`)."""
        return {"skeleton": self.skeleton.to_dict(), "channels": [list(c) for c in self.channels],
                "defaults": self.defaults.cpu(), "heading_scale": self.heading_scale}

    @classmethod
    def from_dict(cls, d: dict) -> "PoseCodec":
        return cls(skeleton=Skeleton.from_dict(d["skeleton"]), channels=tuple(tuple(c) for c in d["channels"]),
                   defaults=torch.as_tensor(d["defaults"], dtype=torch.float64), heading_scale=float(d["heading_scale"]))

    def _check_skeleton(self, skeleton: Skeleton, name: str) -> None:
        if skeleton.joint_names != self.skeleton.joint_names:
            raise ValueError(f"'{name}' is on a skeleton with joints {list(skeleton.joint_names)[:4]}…, "
                             f"expected the codec's skeleton {list(self.skeleton.joint_names)[:4]}…")


# ---------------------------------------------------------------------- error measure (paper eq. 5)
def per_angle_error(x_est: Tensor, x_true: Tensor, *, heading: bool = True) -> Tensor:
    """RMS over time of the wrapped difference of each angle, in degrees (paper eq. 5, before the mean).

    Args:
        x_est, x_true: Tensor[T, m] pose vectors (as :class:`PoseCodec` lays them out) or, with
            ``heading=False``, plain angle arrays [T, n] in degrees.
        heading: the first two columns are the scaled (cos θ, sin θ) pair, compared as one angle via atan2.

    Returns:
        Tensor[n_angles]: per-angle RMS error (heading first when ``heading``).
    """
    check_shape(x_est, "x_est", ["T", "m"])
    check_shape(x_true, "x_true", [x_est.shape[0], x_est.shape[1]])
    if heading:
        if x_est.shape[1] < 2:
            raise ValueError(f"'x_est' must have at least the 2 heading columns, got shape {list(x_est.shape)}")
        def ang(x):
            return torch.cat([torch.rad2deg(torch.atan2(x[:, 1], x[:, 0]))[:, None], x[:, 2:]], dim=1)
        x_est, x_true = ang(x_est), ang(x_true)
    diff = wrap_degrees(x_est.to(torch.float64) - x_true.to(torch.float64))
    return diff.pow(2).mean(0).sqrt()


def angle_error(x_est: Tensor, x_true: Tensor, *, heading: bool = True, mask: Tensor | None = None) -> float:
    """The paper's error (eq. 5): per-angle RMS over time, then the mean over angles, in degrees.

    Args:
        mask: optional Tensor[n_angles] bool: average only these angles (e.g. the ones that vary in training).

    Example:
        >>> x = torch.tensor([[57.3, 0.0, 10.0], [0.0, 57.3, 20.0]])
        >>> round(angle_error(x, x), 6)
        0.0
    """
    per = per_angle_error(x_est, x_true, heading=heading)
    if mask is not None:
        check_shape(mask, "mask", [per.shape[0]])
        if not bool(mask.any()):
            raise ValueError("'mask' selects no angle; expected at least one True")
        per = per[mask.to(torch.bool)]
    return float(per.mean())
