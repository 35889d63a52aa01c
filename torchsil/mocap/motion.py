"""`Motion`: root positions and per-joint Euler angles over time, with batched forward kinematics.

Forward kinematics (BVH semantics): the root's world position is ``root_positions[t]`` (its position
channels replace the rest offset), its world rotation is its local rotation; every other joint j with
parent p has ``R_j = R_p @ L_j`` and ``p_j = p_p + R_p @ offsets[j]``, where ``L_j`` is the joint's
Euler rotation in its own channel order (:func:`torchsil.mocap.rotations.euler_to_matrix`).

The joint angles themselves are the pose vector x of Agarwal & Triggs (2004) §4; this module implements no
paper equation, only the kinematics the silhouettes are rendered from.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape
from torchsil.mocap.rotations import (euler_to_matrix, heading_tilt, matrix_to_euler_continuous, matrix_to_quat,
                        quat_slerp, quat_to_matrix, rotation_about, unwrap_degrees)
from torchsil.mocap.skeleton import Skeleton
from torchsil.runtime.conventions import AXIS_INDEX, MAX_MOTION_FRAMES

__all__ = ["Motion"]



@dataclass(eq=False)
class Motion:
    """A motion capture clip on a :class:`~torchsil.mocap.skeleton.Skeleton`.

    Args:
        skeleton: the hierarchy the angles drive.
        root_positions: world position of the root per frame (file units).
        euler_deg: per frame and joint, the angles (degrees) of the joint's rotation channels in
            ``skeleton.rotation_orders[j]`` order, zero-padded beyond ``len(order)``.
        frame_time: seconds per frame.
        name: a label (the file stem for loaded clips).
        loop: whether the clip is a cycle (DeepMimic ``"Loop": "wrap"``); :meth:`repeat` needs it.

    Shape:
        root_positions ``[T, 3]``, euler_deg ``[T, J, 3]`` (float64 from the loaders, same device and dtype).

    Example:
        >>> sk = Skeleton(("hips", "knee"), (-1, 0), torch.tensor([[0.0, 1.0, 0.0], [0.0, -0.5, 0.0]], dtype=torch.float64),
        ...               ("ZXY", "X"))
        >>> m = Motion(sk, torch.zeros(4, 3, dtype=torch.float64), torch.zeros(4, 2, 3, dtype=torch.float64), 0.01)
        >>> m.num_frames, m.fps, m.joint_positions().shape
        (4, 100.0, torch.Size([4, 2, 3]))
    """

    skeleton: Skeleton
    root_positions: Tensor
    euler_deg: Tensor
    frame_time: float
    name: str = ""
    loop: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.skeleton, Skeleton):
            raise TypeError(f"'skeleton' must be a torchsil Skeleton, got {type(self.skeleton).__name__} instead")
        J = self.skeleton.num_joints
        dims = check_shape(self.root_positions, "root_positions", ["T", 3])
        check_shape(self.euler_deg, "euler_deg", [dims["T"], J, 3])
        if dims["T"] < 1:
            raise ValueError("'root_positions' must hold at least one frame, got 0 frames")
        for name, x in (("root_positions", self.root_positions), ("euler_deg", self.euler_deg)):
            if not torch.is_floating_point(x):
                raise TypeError(f"'{name}' must be a floating-point tensor, got dtype {x.dtype} instead")
        if (self.euler_deg.dtype, self.euler_deg.device) != (self.root_positions.dtype, self.root_positions.device):
            raise ValueError(
                f"'euler_deg' ({self.euler_deg.dtype}, {self.euler_deg.device}) and 'root_positions' "
                f"({self.root_positions.dtype}, {self.root_positions.device}) must share dtype and device")
        self.frame_time = float(check_param("frame_time", self.frame_time, kind=(int, float), low=0.0, low_open=True))
        check_param("name", self.name, kind=str)
        check_param("loop", self.loop, kind=bool)
        pad = self._padding_mask()
        if bool(pad.any()) and bool((self.euler_deg[:, pad] != 0).any()):
            bad = [self.skeleton.joint_names[j] for j in range(J)
                   if bool(pad[j].any()) and bool((self.euler_deg[:, j][:, pad[j]] != 0).any())]
            raise ValueError(
                f"'euler_deg' must be zero beyond each joint's rotation channels, got non-zero padding for joints {bad}")

    def _padding_mask(self) -> Tensor:
        """[J, 3] bool: True where an entry lies beyond the joint's channel count."""
        lengths = torch.tensor([len(o) for o in self.skeleton.rotation_orders], device=self.euler_deg.device)
        return torch.arange(3, device=self.euler_deg.device)[None, :] >= lengths[:, None]

    # --- basic properties ------------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return int(self.root_positions.shape[0])

    def __len__(self) -> int:
        return self.num_frames

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time``."""
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame, ``(T - 1) * frame_time``."""
        return (self.num_frames - 1) * self.frame_time

    # --- kinematics ------------------------------------------------------------------------------------
    def local_rotations(self) -> Tensor:
        """Each joint's rotation relative to its parent, from its Euler channels.

        Returns:
            rotation matrices (joints without rotation channels get the identity).

        Shape:
            ``[T, J, 3, 3]``.
        """
        groups: dict[str, list[int]] = {}
        for j, order in enumerate(self.skeleton.rotation_orders):
            groups.setdefault(order, []).append(j)
        joints, mats = [], []
        for order, js in groups.items():
            idx = torch.tensor(js, device=self.euler_deg.device)
            joints.append(idx)
            mats.append(euler_to_matrix(self.euler_deg[:, idx, : len(order)], order))  # [T, |js|, 3, 3]
        if len(mats) == 1:
            return mats[0]
        # one batched conversion per channel order, then back to joint order (autograd-friendly, no in-place)
        return torch.cat(mats, dim=1)[:, torch.argsort(torch.cat(joints))]

    def global_transforms(self) -> tuple[Tensor, Tensor]:
        """Batched forward kinematics: world rotation and position of every joint at every frame.

        Returns:
            ``(R, p)``: world rotations and positions (file units).

        Shape:
            ``R [T, J, 3, 3]``, ``p [T, J, 3]``.
        """
        local = self.local_rotations()  # [T, J, 3, 3]
        offsets = self.skeleton.offsets.to(device=self.euler_deg.device, dtype=self.euler_deg.dtype)  # [J, 3]
        R_list: list[Tensor] = []
        p_list: list[Tensor] = []
        for j, parent in enumerate(self.skeleton.parents):
            if parent < 0:
                R_list.append(local[:, j])
                p_list.append(self.root_positions)
            else:
                Rp = R_list[parent]  # [T, 3, 3]
                R_list.append(Rp @ local[:, j])
                p_list.append(p_list[parent] + Rp @ offsets[j])
        return torch.stack(R_list, dim=1), torch.stack(p_list, dim=1)

    def joint_positions(self) -> Tensor:
        """World joint positions by forward kinematics (file units). Shape: ``[T, J, 3]``."""
        return self.global_transforms()[1]

    def end_site_positions(self) -> Tensor:
        """World positions of the end sites, in ``sorted(skeleton.end_sites)`` order. Shape: ``[T, E, 3]``."""
        R, p = self.global_transforms()
        sites = self.skeleton.end_sites
        if not sites:
            return p.new_zeros(self.num_frames, 0, 3)
        idx = torch.tensor(list(sites), device=p.device)
        off = torch.stack([o.to(device=p.device, dtype=p.dtype) for o in sites.values()], dim=0)  # [E, 3]
        return p[:, idx] + (R[:, idx] @ off[None, :, :, None]).squeeze(-1)

    # --- editing ---------------------------------------------------------------------------------------
    def _replace(self, root_positions: Tensor, euler_deg: Tensor, frame_time: float | None = None,
                 name: str | None = None) -> "Motion":
        return Motion(self.skeleton, root_positions, euler_deg,
                      self.frame_time if frame_time is None else frame_time,
                      self.name if name is None else name, self.loop)

    def _euler_from_matrices(self, R: Tensor, reference_deg: Tensor, fallback_deg: Tensor) -> Tensor:
        """Local rotation matrices [T, J, 3, 3] back to the skeleton's channel orders, continuous in time.

        3-channel joints use :func:`matrix_to_euler_continuous` starting near ``reference_deg [J, 3]``; joints
        with fewer channels cannot represent every rotation and take ``fallback_deg [T, J, 3]`` instead.
        """
        out = fallback_deg.clone()
        groups: dict[str, list[int]] = {}
        for j, order in enumerate(self.skeleton.rotation_orders):
            if len(order) == 3:
                groups.setdefault(order, []).append(j)
        for order, joints in groups.items():
            idx = torch.tensor(joints, device=R.device)
            out[:, idx] = matrix_to_euler_continuous(R[:, idx], order, reference_deg=reference_deg[idx])
        return out

    def resample(self, fps: float) -> "Motion":
        """The clip at another frame rate over the same time span.

        New frames at ``t_k = k / fps`` for ``k = 0 .. floor(duration · fps)``; each lies between source frames
        i and i + 1 with weight u: root positions are lerped, 3-channel joint rotations slerped (through
        quaternions) and converted back to Euler angles continuously (starting from the source's first
        frame, so angles stay on the source's branch); joints with 1 or 2 channels lerp their angles (a
        single-axis slerp is exactly that lerp).

        Args:
            fps: the new frame rate (frames per second).

        Returns:
            a new Motion with ``frame_time = 1 / fps``.

        Raises:
            ValueError: ``fps`` not positive, or the result would have more than
                :data:`torchsil.runtime.conventions.MAX_MOTION_FRAMES` frames (checked before allocating).
        """
        check_param("fps", fps, kind=(int, float), low=0.0, low_open=True)
        if not math.isfinite(fps):
            raise ValueError(f"'fps' must be a finite positive number, got {fps!r} instead")
        T = self.num_frames
        dev, dt = self.euler_deg.device, self.euler_deg.dtype
        n_new = int(math.floor(self.duration * fps + 1e-6)) + 1
        if n_new > MAX_MOTION_FRAMES:
            raise ValueError(f"'fps' = {fps:g} would resample motion {self.name!r} ({self.duration:g} s) to {n_new} "
                             f"frames, more than MAX_MOTION_FRAMES = {MAX_MOTION_FRAMES}")
        times = torch.arange(n_new, device=dev, dtype=torch.float64) / float(fps)
        pos = times / self.frame_time
        if T == 1:
            i0 = torch.zeros(n_new, dtype=torch.long, device=dev)
            u = torch.zeros(n_new, dtype=dt, device=dev)
        else:
            i0 = torch.clamp(torch.floor(pos + 1e-9).long(), 0, T - 2)
            u = torch.clamp(pos - i0.to(torch.float64), 0.0, 1.0).to(dt)
        i1 = torch.clamp(i0 + 1, max=T - 1)
        root = torch.lerp(self.root_positions[i0], self.root_positions[i1], u[:, None])
        # 1- and 2-channel joints: lerp the angles, unwrapped first so that a file's jump from 179 to -179
        # interpolates through 180 and not through 0
        src = unwrap_degrees(self.euler_deg, dim=0)
        linear = torch.lerp(src[i0], src[i1], u[:, None, None])
        q = matrix_to_quat(self.local_rotations())  # [T, J, 4]
        q_new = quat_slerp(q[i0], q[i1], u[:, None].expand(n_new, self.skeleton.num_joints))
        euler = self._euler_from_matrices(quat_to_matrix(q_new), self.euler_deg[0], linear)
        return self._replace(root, euler, frame_time=1.0 / float(fps))

    def slice(self, start: int, stop: int) -> "Motion":
        """Frames ``start:stop`` (Python slice semantics, negative indices allowed); must not be empty."""
        check_param("start", start, kind=int)
        check_param("stop", stop, kind=int)
        idx = range(self.num_frames)[start:stop]
        if len(idx) == 0:
            raise ValueError(f"slice({start}, {stop}) of a {self.num_frames}-frame motion is empty")
        m = self._replace(self.root_positions[idx.start:idx.stop].clone(), self.euler_deg[idx.start:idx.stop].clone())
        m.loop = False
        return m

    def repeat(self, n: int) -> "Motion":
        """``n`` cycles of a looping clip, the root carried on from cycle to cycle (as DeepMimic does).

        As in DeepMimic, the last frame of a cycle is the seam: it is also the first frame of the next cycle,
        so the result has ``n · (T − 1) + 1`` frames. Cycle k is cycle 0 moved by ``G^k``, where G is the
        ground-plane rigid motion taking the first frame's root to the last frame's: the heading change
        ``Δθ`` (about ``up``, from :func:`torchsil.mocap.rotations.heading_tilt`) and the horizontal translation.
        Heights and the root's tilt are not changed.

        Args:
            n: number of cycles (>= 1), such that ``n · (T − 1) + 1`` is at most
                :data:`torchsil.runtime.conventions.MAX_MOTION_FRAMES`.

        Returns:
            a new Motion (``loop`` stays True).

        Raises:
            ValueError: ``n`` below 1 or too large for the frame cap, or the clip does not loop or has 1 frame.
        """
        check_param("n", n, kind=int, low=1)
        if not self.loop:
            raise ValueError(f"repeat() needs a looping clip (loop=True); motion {self.name!r} is not marked as looping")
        T = self.num_frames
        if T < 2:
            raise ValueError("repeat() needs a clip of at least 2 frames (the last frame is the seam)")
        n_frames = n * (T - 1) + 1
        if n_frames > MAX_MOTION_FRAMES:
            raise ValueError(f"'n' = {n} cycles of the {T}-frame motion {self.name!r} would be {n_frames} frames, "
                             f"more than MAX_MOTION_FRAMES = {MAX_MOTION_FRAMES} (at most "
                             f"{(MAX_MOTION_FRAMES - 1) // (T - 1)} cycles of this clip)")
        if n == 1:
            return self._replace(self.root_positions.clone(), self.euler_deg.clone())
        root_order = self.skeleton.rotation_orders[0]
        up = self.skeleton.up
        ui = AXIS_INDEX[up]
        local = self.local_rotations()  # [T, J, 3, 3]
        R_root = local[:, 0]
        theta, _ = heading_tilt(R_root[[0, -1]], up)
        d_theta = theta[1] - theta[0]
        if len(root_order) < 3 and bool(d_theta.abs() > 1e-9):
            raise ValueError(
                f"repeat() must turn the root by {float(d_theta):.3f} deg per cycle, which the root's "
                f"{root_order!r} channels cannot represent")
        R_step = rotation_about(up, d_theta)  # [3, 3]
        p0 = self.root_positions[0].clone()
        p0[ui] = 0.0
        pl = self.root_positions[-1].clone()
        pl[ui] = 0.0
        # G(x) = R_step (x - p0_ground) + pl_ground : maps frame 0's ground pose to the last frame's
        roots = [self.root_positions]
        eulers = [self.euler_deg]
        rot = torch.eye(3, dtype=R_step.dtype, device=R_step.device)
        trans = torch.zeros(3, dtype=R_step.dtype, device=R_step.device)
        for _ in range(1, n):
            # compose G with the accumulated transform: x -> R_step (rot x + trans - p0) + pl
            rot, trans = R_step @ rot, R_step @ (trans - p0) + pl
            body = self.root_positions[1:]  # the seam frame (0) is the previous cycle's last frame
            roots.append(body @ rot.T + trans)
            if len(root_order) == 3:
                new_R = rot @ R_root[1:]
                ang = self.euler_deg[1:].clone()
                ang[:, 0] = matrix_to_euler_continuous(new_R, root_order, reference_deg=eulers[-1][-1, 0])
            else:
                ang = self.euler_deg[1:].clone()
            eulers.append(ang)
        return self._replace(torch.cat(roots, dim=0), torch.cat(eulers, dim=0))

    def turned(self, deg_per_s: float) -> "Motion":
        """The same motion walked along a curve: the heading turns by ``deg_per_s`` degrees per second about the
        skeleton's up axis (positive: counter-clockwise seen from above, a left turn for a body facing along its
        heading), and the ground path bends with it.

        Frame t is rotated by θ_t = ``deg_per_s`` · t · frame_time about the up axis: the root's rotation becomes
        R(θ_t) R_root(t), and its ground displacement from frame t − 1 to t is the original one rotated by θ_t
        (heights unchanged, frame 0 unchanged). The joints' local angles are untouched, so the pose relative to
        the body is the recorded one; only the turn is added (the legs do not bank into it, as a real turning
        walk would). Its use: a straight walk made to turn, to validate or test a tracker on every heading.

        Args:
            deg_per_s: a finite number (0 returns an unchanged copy).

        Raises:
            ValueError: ``deg_per_s`` not finite, or the root has fewer than 3 rotation channels (it cannot turn).
        """
        check_param("deg_per_s", deg_per_s, kind=(int, float))
        if not math.isfinite(deg_per_s):
            raise ValueError(f"'deg_per_s' must be a finite number, got {deg_per_s!r} instead")
        root_order = self.skeleton.rotation_orders[0]
        if deg_per_s != 0 and len(root_order) < 3:
            raise ValueError(f"turned() needs a root with 3 rotation channels to turn it; motion {self.name!r}'s "
                             f"root has {root_order!r}")
        if deg_per_s == 0:
            return self._replace(self.root_positions.clone(), self.euler_deg.clone())
        T, dev, dt = self.num_frames, self.root_positions.device, self.root_positions.dtype
        up = self.skeleton.up
        ui = AXIS_INDEX[up]
        theta = torch.arange(T, device=dev, dtype=dt) * (float(deg_per_s) * self.frame_time)
        R = rotation_about(up, theta)  # [T, 3, 3]
        step = self.root_positions.diff(dim=0)  # [T-1, 3]
        step[:, ui] = 0.0
        ground = torch.cat([self.root_positions[:1], (R[1:] @ step[:, :, None]).squeeze(-1)]).cumsum(0)
        roots = ground.clone()
        roots[:, ui] = self.root_positions[:, ui]
        R_root = R @ self.local_rotations()[:, 0]
        euler = self.euler_deg.clone()
        euler[:, 0] = matrix_to_euler_continuous(R_root, root_order, reference_deg=self.euler_deg[0, 0])
        return self._replace(roots, euler)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "Motion":
        """A copy on ``device`` / in ``dtype`` (skeleton included)."""
        return Motion(self.skeleton.to(device=device, dtype=dtype),
                      self.root_positions.to(device=device, dtype=dtype),
                      self.euler_deg.to(device=device, dtype=dtype), self.frame_time, self.name, self.loop)

    def __repr__(self) -> str:
        return (f"Motion({self.name!r}, {self.num_frames} frames at {self.fps:.3f} fps, "
                f"{self.skeleton.num_joints} joints, loop={self.loop}, dtype={self.euler_deg.dtype})")

