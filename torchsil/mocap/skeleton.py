"""`Skeleton`: the fixed part of a motion capture hierarchy (names, parents, rest offsets, channel orders).

A skeleton is topologically sorted (``parents[j] < j``, one root at index 0 with parent -1), exactly as the
joints appear in a BVH file. Offsets are in file units (BVH) or metres (DeepMimic). Rotation orders are the
BVH rotation channel letters of each joint, outermost first (``"ZXY"``, ``"Z"``, ``""`` for a joint without
rotation channels); see :mod:`torchsil.mocap.rotations` for the convention.

Implements no paper equation: the joint-angle pose vector of Agarwal & Triggs (2004) §4 is defined over it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape, check_tensor
from torchsil.runtime.conventions import AXIS_INDEX

__all__ = ["Skeleton"]



@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy with rest offsets, per-joint Euler channel orders and optional end sites.

    Args:
        joint_names: unique joint names, in file order.
        parents: parent index of each joint; -1 for the root (index 0 only); ``parents[j] < j``.
        offsets: rest offset of each joint from its parent, in the parent's frame (file units). The root's
            offset is its rest position; in a motion the root position channels replace it.
        rotation_orders: per joint, its rotation channel letters, outermost first (0 to 3 letters of XYZ).
        end_sites: joint index -> offset ``[3]`` of its BVH ``End Site`` (a leaf tip without channels).
        up: the vertical axis, ``"y"`` or ``"z"``.

    Shape:
        offsets ``[J, 3]`` (float64 from the loaders), each end site ``[3]``.

    Example:
        >>> sk = Skeleton(("hips", "knee"), (-1, 0), torch.tensor([[0.0, 1.0, 0.0], [0.0, -0.5, 0.0]], dtype=torch.float64),
        ...               ("ZXY", "X"), {1: torch.tensor([0.0, -0.5, 0.0], dtype=torch.float64)})
        >>> sk.num_joints, sk.index("knee"), sk.children(0), sk.height()
        (2, 1, [1], 1.0)
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: Tensor
    rotation_orders: tuple[str, ...]
    end_sites: dict[int, Tensor] = field(default_factory=dict)
    up: str = "y"

    def __post_init__(self) -> None:
        names = tuple(self.joint_names)
        parents = tuple(int(p) for p in self.parents)
        orders = tuple(self.rotation_orders)
        J = len(names)
        if J == 0:
            raise ValueError("'joint_names' must name at least one joint (the root), got none")
        if any(not isinstance(n, str) or not n for n in names):
            raise TypeError(f"'joint_names' must be non-empty strings, got {names!r} instead")
        if len(set(names)) != J:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"'joint_names' must be unique, got duplicates {dup} instead")
        if len(parents) != J:
            raise ValueError(f"'parents' must have one entry per joint ({J}), got {len(parents)} instead")
        if parents[0] != -1:
            raise ValueError(f"'parents[0]' must be -1 (joint 0 is the root), got {parents[0]} instead")
        for j, p in enumerate(parents[1:], start=1):
            if not 0 <= p < j:
                raise ValueError(
                    f"'parents' must be topologically sorted (0 <= parents[j] < j for j >= 1), "
                    f"got parents[{j}] = {p} for joint {names[j]!r} instead")
        check_shape(self.offsets, "offsets", [J, 3])
        if not torch.is_floating_point(self.offsets):
            raise TypeError(f"'offsets' must be a floating-point tensor, got dtype {self.offsets.dtype} instead")
        if len(orders) != J:
            raise ValueError(f"'rotation_orders' must have one entry per joint ({J}), got {len(orders)} instead")
        clean_orders = []
        for j, o in enumerate(orders):
            if not isinstance(o, str) or len(o) > 3 or any(c not in "XYZxyz" for c in o):
                raise ValueError(
                    f"'rotation_orders[{j}]' (joint {names[j]!r}) must be 0 to 3 letters of 'XYZ', got {o!r} instead")
            clean_orders.append(o.upper())
        if not isinstance(self.end_sites, dict):
            raise TypeError(f"'end_sites' must be a dict joint index -> Tensor[3], got {type(self.end_sites).__name__}")
        sites = {}
        for j, off in self.end_sites.items():
            if not isinstance(j, int) or not 0 <= j < J:
                raise ValueError(f"'end_sites' keys must be joint indices in [0, {J}), got {j!r} instead")
            check_shape(check_tensor(off, f"end_sites[{j}]"), f"end_sites[{j}]", [3])
            sites[j] = off.to(device=self.offsets.device, dtype=self.offsets.dtype)
        check_param("up", self.up, choices=("y", "z"))
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "rotation_orders", tuple(clean_orders))
        object.__setattr__(self, "end_sites", dict(sorted(sites.items())))

    # --- structure -------------------------------------------------------------------------------------
    @property
    def num_joints(self) -> int:
        """Number of joints J (end sites not counted)."""
        return len(self.joint_names)

    def index(self, name: str) -> int:
        """Index of the joint called ``name``; ``KeyError`` listing the names when there is none."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r}; joints are {list(self.joint_names)}") from None

    def children(self, j: int) -> list[int]:
        """Indices of the joints whose parent is ``j`` (in file order)."""
        check_param("j", j, kind=int, low=0, high=self.num_joints - 1)
        return [c for c, p in enumerate(self.parents) if p == j]

    # --- geometry --------------------------------------------------------------------------------------
    def rest_positions(self) -> Tensor:
        """Joint positions in the rest pose (all angles zero, root at its offset).

        Returns:
            positions in file units.

        Shape:
            ``[J, 3]``.
        """
        out = []
        for j, p in enumerate(self.parents):
            out.append(self.offsets[j] if p < 0 else out[p] + self.offsets[j])
        return torch.stack(out, dim=0)

    def end_site_rest_positions(self) -> Tensor:
        """End site positions in the rest pose, in ``sorted(end_sites)`` order. Shape: ``[E, 3]``."""
        rest = self.rest_positions()
        if not self.end_sites:
            return rest.new_zeros(0, 3)
        return torch.stack([rest[j] + off for j, off in self.end_sites.items()], dim=0)

    def height(self) -> float:
        """Rest-pose standing height estimate: highest minus lowest point (joints and end sites) along ``up``.

        For a T- or A-pose rest skeleton this is the head-top (or head joint) to sole distance in file
        units; divide by the units per metre to compare with a person's height.
        """
        pts = torch.cat((self.rest_positions(), self.end_site_rest_positions()), dim=0)
        h = pts[:, AXIS_INDEX[self.up]]
        return float(h.max() - h.min())

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "Skeleton":
        """A copy with offsets (and end sites) on ``device`` / in ``dtype``."""
        return Skeleton(self.joint_names, self.parents, self.offsets.to(device=device, dtype=dtype),
                        self.rotation_orders,
                        {j: o.to(device=device, dtype=dtype) for j, o in self.end_sites.items()}, self.up)

    # --- plain data ------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain data (lists, strings, CPU tensors) for a checkpoint; :meth:`from_dict` inverts it."""
        return {"joint_names": list(self.joint_names), "parents": list(self.parents),
                "offsets": self.offsets.detach().cpu().double(), "rotation_orders": list(self.rotation_orders),
                "end_sites": {int(j): o.detach().cpu().double() for j, o in self.end_sites.items()}, "up": self.up}

    @classmethod
    def from_dict(cls, d: dict) -> "Skeleton":
        """Rebuild a skeleton from :meth:`to_dict` output."""
        return cls(tuple(d["joint_names"]), tuple(int(p) for p in d["parents"]),
                   torch.as_tensor(d["offsets"], dtype=torch.float64), tuple(d["rotation_orders"]),
                   {int(j): torch.as_tensor(o, dtype=torch.float64) for j, o in d["end_sites"].items()}, d["up"])

    # --- identity --------------------------------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Skeleton):
            return NotImplemented
        if (self.joint_names, self.parents, self.rotation_orders, self.up, tuple(self.end_sites)) != (
                other.joint_names, other.parents, other.rotation_orders, other.up, tuple(other.end_sites)):
            return False

        def same(a: Tensor, b: Tensor) -> bool:
            return torch.equal(a.detach().cpu().double(), b.detach().cpu().double())

        return same(self.offsets, other.offsets) and all(
            same(self.end_sites[j], other.end_sites[j]) for j in self.end_sites)

    def __hash__(self) -> int:
        return hash((self.joint_names, self.parents, self.rotation_orders, self.up))

    def __repr__(self) -> str:
        return (f"Skeleton({self.num_joints} joints, root {self.joint_names[0]!r}, up={self.up!r}, "
                f"{len(self.end_sites)} end sites, orders {sorted(set(self.rotation_orders))})")
