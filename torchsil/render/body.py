"""Capsule body model for any mocap skeleton: which bones to draw, how thick, and which make the trunk.

A :class:`BodyModel` is a list of tapered capsules between *points*: the skeleton's joints ``0 .. J-1``
followed by its end sites ``J .. J+E-1`` (``sorted(skeleton.end_sites)`` order), as returned per frame by
:func:`body_points`. Radii are fractions of the rest-pose height (:meth:`Skeleton.height`) times ``build``.

Classification rule (rest pose, heights measured along ``skeleton.up``; ``H`` = height; lengths in H):

1. **Legs** are the chains reaching the lowest points: the lowest leaf ``L1``, and the lowest leaf ``L2``
   whose tree path to ``L1`` leaves and rejoins it at least 0.3 H away on both sides (so not a heel or toe
   of the same foot). The pelvis point ``P`` is their lowest common ancestor; each leg chain runs from ``P``.
   On a leg chain the *hip* is the start of the first bone at least 0.15 H long that points mostly down
   (descent >= 0.6 × length), the *ankle* the end of the last such bone, the *knee* the chain point
   between them nearest half way (by path length). Bones before the hip are ``pelvis``; hip→knee ``thigh``,
   knee→ankle ``shin``, ankle→tip ``foot``.
2. **Head**: the top ``T`` is the highest leaf outside the two legs' subtrees (rest poses have the arms
   below the head: T-, A- or arms-down poses). The spine is the tree path ``P → T``.
3. **Arms** are the chains branching off the spine that reach farthest: for each other leaf, its reach is
   its distance to the spine point where its path leaves the spine; the first arm tip has the largest reach
   (leaves named ``*thumb*`` only when nothing else qualifies), the second the largest among the leaves at
   least 0.3 H (path length) away from the first. Each must reach 0.2 H. On an arm chain the *elbow* is a
   joint named like ``elbow`` / ``forearm`` / ``lowerarm`` lying 30–85 % of the way along it, otherwise the
   joint nearest 42 % of the chain length from the tip; the *shoulder* is the start of the last real bone
   before the elbow, the *wrist* the end of the first real bone after it. Bones before the shoulder are the
   clavicle (``torso``), shoulder→elbow ``upper_arm``, elbow→wrist ``forearm``, wrist→tip ``hand`` (a ball
   when the chain ends at the wrist).
4. **Spine**: the *head base* is the last spine point at least 0.05 H (path length) below ``T``; the
   ``head`` capsule lies on the line head base → ``T`` (two virtual points) so that its outline spans
   0.135 statures below the crown, whatever height the skeleton puts its head joint at. The crown is ``T``,
   or higher where ``T`` is below ``1.85 ×`` the hips' height (the stature the legs imply), by at most
   0.135 H (CMU's head end site is mid-skull or at the skull's base, so CMU bodies come out 4–11 % taller
   than ``Skeleton.height()``). A ``neck`` capsule joins the head base to the chin when the chin is above
   it. The *neck base* is the last spine point before the head base that is at most 0.01 H above the
   shoulders' mean height; ``P`` → neck base is ``torso``, neck base → head base
   ``neck``.
5. **Trunk**: the torso, pelvis and clavicle capsules plus the six capsules between the two hips and two
   shoulder corners share hull id 0 (a corner sits a fifth of the way in along the clavicle's last bone
   and its radius down towards the hip, so the shoulder's top is at the joint's height), so
   :mod:`torchsil.render.silhouettes` fills each image row between them: the convex hull of the four corners, plus the
   spine's depth; wide from the front, narrow from the side.

Bones shorter than 0.005 H are skipped (CMU's zero-offset ``LHipJoint`` and friends), and so are bones on
no chain: fingers and thumbs off the hand chain, toes beside the foot chain. Sides: the forward direction is
the mean horizontal ankle→toe direction; ``left = up × forward``.

Typical use (the body fills ``Camera.fill`` of the image, its middle at the centre)::

    body = body_model(motion.skeleton)
    pts = body_points(motion)
    masks = render_silhouettes(pts, body, azimuths, up=motion.skeleton.up, height=body.stature,
                               target=standing_centre(pts, body, motion.skeleton.up))

Implements no paper equation: it stands in for the POSER body used to render the paper's training data.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape, check_tensor
from torchsil.render.variation import BodyShape, Outfit
from torchsil.runtime.conventions import AXIS_INDEX

__all__ = ["BodyModel", "body_model", "body_points", "KINDS", "RADII"]

KINDS = ("torso", "head", "thigh", "shin", "foot", "upper_arm", "forearm", "hand", "neck", "pelvis",
         "cloth", "hair", "bag")

RADII: dict[str, tuple[float, ...]] = {  # (proximal, ..., distal) radius as a fraction of the body height
    "pelvis": (0.060, 0.045),
    "torso": (0.060, 0.065, 0.065, 0.040),  # spine profile: pelvis, belly, chest, neck base
    "clavicle": (0.045, 0.040),  # drawn as kind "torso"
    "hip_corner": (0.045, 0.045),  # trunk hull corners at the hips ...
    "shoulder_corner": (0.040, 0.040),  # ... and near the shoulder joints
    "neck": (0.030, 0.030),
    "head": (0.048, 0.050),  # chin, crown: a capsule whose outline spans the top 0.135 H
    "thigh": (0.050, 0.034),
    "shin": (0.034, 0.023),
    "foot": (0.023, 0.015),
    "upper_arm": (0.030, 0.024),
    "forearm": (0.024, 0.018),
    "hand": (0.020, 0.014),
    "hand_ball": (0.022, 0.022),  # when the arm chain ends at the wrist
}

_MIN_BONE = 0.005  # bones shorter than this (in heights) are degenerate
_HEAD = 0.135  # head height (chin to crown) per stature
_STATURE_PER_HIP = 1.85  # stature / hip-joint height (adults: the hip joint is at 0.52-0.55 of stature)
_ELBOW = re.compile(r"elbow|fore_?arm|lower_?arm", re.IGNORECASE)
_THUMB = re.compile(r"thumb", re.IGNORECASE)


@dataclass(frozen=True, eq=False)
class BodyModel:
    """Tapered capsules between body points (joints ``0..J-1`` then end sites ``J..J+E-1``).

    Args:
        start: first point of each capsule.
        end: second point of each capsule (may equal ``start``: a ball).
        radius_start: radius at ``start`` (skeleton units).
        radius_end: radius at ``end`` (skeleton units).
        kinds: body part of each capsule, one of :data:`KINDS`.
        hull: per capsule a group id; capsules sharing an id >= 0 are drawn as one row-convex shape (on
            each image row, from the leftmost to the rightmost point any member covers: the convex hull
            of their discs when all pairs are members), the trunk; -1 draws a capsule alone. ``None``: all
            alone.
        sides: ``"left"``, ``"right"`` or ``"center"`` per capsule (``None``: unknown).
        virtual_index: virtual points, each a fixed affine combination ``Σ_k w_k · p_{index_k}`` of real
            points (weights from ``virtual_weight``, summing to 1; weights outside [0, 1] extrapolate).
            Virtual point ``v`` has index ``num_points + v``: the head is placed this way (its outline spans
            the top 0.135 H below the head tip, whatever the skeleton's head joint) and so are the shoulder
            corners of the trunk.
        virtual_weight: the affine weights of each virtual point.
        num_points: the number of real points (J + E) the model was built for; required with virtual points.
        centre_drop: how far (skeleton units, along up) the middle of the standing rest body, sole to crown,
            lies below point 0 (the root): see :func:`torchsil.render.silhouettes.standing_centre`.
        stature: the rest body's sole-to-crown height in skeleton units (``Skeleton.height()`` or up to a
            head more, see the crown rule); pass it as ``height`` to the renderer for an exact ``fill``.

    Shape:
        start, end, hull ``[S]`` long; radius_start, radius_end ``[S]`` float; virtual_index ``[V, K]`` long;
        virtual_weight ``[V, K]`` float.
    """

    start: Tensor  # [S] long
    end: Tensor  # [S] long
    radius_start: Tensor  # [S] float64, skeleton units
    radius_end: Tensor  # [S]
    kinds: tuple[str, ...]
    hull: Tensor | None = None  # [S] long, -1 = drawn alone
    sides: tuple[str, ...] | None = None
    virtual_index: Tensor | None = None  # [V, K] long: virtual point v = sum_k w[v, k] * points[index[v, k]]
    virtual_weight: Tensor | None = None  # [V, K] float64, affine weights (each row sums to 1)
    num_points: int | None = None  # J + E: indices >= num_points are virtual points
    centre_drop: float = 0.0  # the standing body's mid-height (sole to crown) lies this far below point 0
    stature: float | None = None  # sole-to-crown height of the standing rest body, skeleton units
    virtual_push_index: Tensor | None = None  # [V, 4] long: (a, b, c, d) real points of a normal n = (b-a) x (d-c)
    virtual_push: Tensor | None = None  # [V] float: virtual point v moves push[v] along n / |n| (0: not at all)

    def __post_init__(self) -> None:
        dims = check_shape(self.start, "start", ["S"])
        S = dims["S"]
        check_shape(self.end, "end", [S])
        for name in ("start", "end"):
            t = getattr(self, name)
            if t.dtype != torch.long:
                raise TypeError(f"'{name}' must be a long tensor of point indices, got dtype {t.dtype} instead")
            if S and int(t.min()) < 0:
                raise ValueError(f"'{name}' must hold point indices >= 0, got {int(t.min())} instead")
        for name in ("radius_start", "radius_end"):
            t = check_tensor(getattr(self, name), name)
            check_shape(t, name, [S])
            if not torch.is_floating_point(t):
                raise TypeError(f"'{name}' must be a floating-point tensor, got dtype {t.dtype} instead")
            if S and not bool((t >= 0).all() & torch.isfinite(t).all()):
                raise ValueError(f"'{name}' must be finite and >= 0, got min {float(t.min())} instead")
        kinds = tuple(self.kinds)
        if len(kinds) != S:
            raise ValueError(f"'kinds' must have one entry per capsule ({S}), got {len(kinds)} instead")
        bad = sorted({k for k in kinds if k not in KINDS})
        if bad:
            raise ValueError(f"'kinds' must be among {list(KINDS)}, got {bad} instead")
        object.__setattr__(self, "kinds", kinds)
        if self.hull is not None:
            check_shape(self.hull, "hull", [S])
            if self.hull.dtype != torch.long:
                raise TypeError(f"'hull' must be a long tensor, got dtype {self.hull.dtype} instead")
        vi, vw = self.virtual_index, self.virtual_weight
        if vi is not None or vw is not None:
            if vi is None or vw is None or self.num_points is None:
                raise ValueError("'virtual_index', 'virtual_weight' and 'num_points' must be given together")
            d = check_shape(vi, "virtual_index", ["V", "K"])
            check_shape(vw, "virtual_weight", [d["V"], d["K"]])
            if vi.dtype != torch.long:
                raise TypeError(f"'virtual_index' must be a long tensor of point indices, got dtype {vi.dtype} instead")
            check_param("num_points", self.num_points, kind=int, low=1)
            if vi.numel() and not (0 <= int(vi.min()) and int(vi.max()) < self.num_points):
                raise ValueError(f"'virtual_index' must hold real point indices in [0, {self.num_points}), got "
                                 f"[{int(vi.min())}, {int(vi.max())}] instead")
            if vi.numel() and not bool(((vw.sum(-1) - 1).abs() < 1e-9).all()):
                raise ValueError(f"'virtual_weight' rows must sum to 1 (affine combinations), got sums "
                                 f"{vw.sum(-1).tolist()} instead")
        pi, pd = self.virtual_push_index, self.virtual_push
        if pi is not None or pd is not None:
            if pi is None or pd is None or vi is None:
                raise ValueError("'virtual_push_index' and 'virtual_push' must be given together, with virtual points")
            check_shape(pi, "virtual_push_index", [vi.shape[0], 4])
            check_shape(pd, "virtual_push", [vi.shape[0]])
            if pi.dtype != torch.long:
                raise TypeError(f"'virtual_push_index' must be a long tensor, got dtype {pi.dtype} instead")
            if pi.numel() and not (0 <= int(pi.min()) and int(pi.max()) < self.num_points):
                raise ValueError(f"'virtual_push_index' must hold real point indices in [0, {self.num_points}), got "
                                 f"[{int(pi.min())}, {int(pi.max())}] instead")
            if not (torch.is_floating_point(pd) and bool(torch.isfinite(pd).all())):
                raise ValueError("'virtual_push' must be a finite floating-point tensor")
        if self.num_points is not None:
            check_param("num_points", self.num_points, kind=int, low=1)
            limit = self.num_points + (0 if vi is None else vi.shape[0])
            if S and int(torch.maximum(self.start, self.end).max()) >= limit:
                raise ValueError(f"'start'/'end' must index the {limit} real and virtual points, got "
                                 f"{int(torch.maximum(self.start, self.end).max())} instead")
        if self.sides is not None:
            sides = tuple(self.sides)
            if len(sides) != S or any(s not in ("left", "right", "center") for s in sides):
                raise ValueError(f"'sides' must be {S} of 'left'/'right'/'center', got {sides!r} instead")
            object.__setattr__(self, "sides", sides)

    @property
    def num_capsules(self) -> int:
        """Number of capsules S."""
        return int(self.start.numel())

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "BodyModel":
        """A copy on ``device`` with radii in ``dtype`` (indices stay long)."""
        return BodyModel(self.start.to(device), self.end.to(device), self.radius_start.to(device, dtype),
                         self.radius_end.to(device, dtype), self.kinds,
                         None if self.hull is None else self.hull.to(device), self.sides,
                         None if self.virtual_index is None else self.virtual_index.to(device),
                         None if self.virtual_weight is None else self.virtual_weight.to(device, dtype),
                         self.num_points, self.centre_drop, self.stature,
                         None if self.virtual_push_index is None else self.virtual_push_index.to(device),
                         None if self.virtual_push is None else self.virtual_push.to(device, dtype))

    def expand_points(self, points: Tensor) -> Tensor:
        """Append the virtual points to real body points.

        Shape:
            ``[B, P, 3]`` → ``[B, P + V, 3]`` (unchanged without virtual points).
        """
        dims = check_shape(points, "points", ["B", "P", 3])
        if self.num_points is not None and dims["P"] != self.num_points:
            raise ValueError(f"'points' must have the body's {self.num_points} points (joints then end sites), "
                             f"got {dims['P']} instead")
        if self.virtual_index is None or self.virtual_index.shape[0] == 0:
            return points
        idx = self.virtual_index.to(points.device)  # [V, K]
        w = self.virtual_weight.to(device=points.device, dtype=points.dtype)  # [V, K]
        virtual = (points[:, idx] * w[None, :, :, None]).sum(2)  # [B, V, 3]
        if self.virtual_push is not None:
            pi = self.virtual_push_index.to(points.device)  # [V, 4]
            n = torch.linalg.cross(points[:, pi[:, 1]] - points[:, pi[:, 0]],
                                   points[:, pi[:, 3]] - points[:, pi[:, 2]], dim=-1)  # [B, V, 3]
            n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            virtual = virtual + self.virtual_push.to(device=points.device, dtype=points.dtype)[None, :, None] * n
        return torch.cat((points, virtual), dim=1)

    def count(self, kind: str) -> int:
        """Number of capsules of ``kind``."""
        check_param("kind", kind, choices=KINDS)
        return sum(k == kind for k in self.kinds)

    def __repr__(self) -> str:
        counts = {k: self.count(k) for k in KINDS if self.count(k)}
        return f"BodyModel({self.num_capsules} capsules, {counts})"


# --- classification helpers ---------------------------------------------------------------------------
class _Tree:
    """Points (joints then end sites) of a rest skeleton with parents, positions and heights."""

    def __init__(self, skeleton) -> None:
        J = skeleton.num_joints
        sites = list(skeleton.end_sites)
        self.names = list(skeleton.joint_names) + [f"{skeleton.joint_names[j]}/End" for j in sites]
        self.parent = list(skeleton.parents) + sites
        rest = skeleton.rest_positions().detach().to("cpu", torch.float64)
        ends = skeleton.end_site_rest_positions().detach().to("cpu", torch.float64)
        self.pos = torch.cat((rest, ends), dim=0)  # [P, 3]
        self.P = J + len(sites)
        self.up = AXIS_INDEX[skeleton.up]
        self.H = float(skeleton.height())
        self.h = (self.pos[:, self.up] - self.pos[:, self.up].min()) / self.H  # heights in H
        self.children: list[list[int]] = [[] for _ in range(self.P)]
        for i, p in enumerate(self.parent):
            if p >= 0:
                self.children[p].append(i)
        self.leaves = [i for i in range(self.P) if not self.children[i]]

    def dist(self, i: int, j: int) -> float:
        return float((self.pos[i] - self.pos[j]).norm()) / self.H

    def ancestors(self, i: int) -> list[int]:
        """i, parent(i), ..., root."""
        out = [i]
        while self.parent[out[-1]] >= 0:
            out.append(self.parent[out[-1]])
        return out

    def path(self, i: int, j: int) -> list[int]:
        """Tree path from i to j (both included)."""
        ai, aj = self.ancestors(i), self.ancestors(j)
        common = set(ai) & set(aj)
        lca = next(a for a in ai if a in common)
        up = ai[: ai.index(lca) + 1]
        down = aj[: aj.index(lca)][::-1]
        return up + down

    def length(self, chain: list[int]) -> float:
        return sum(self.dist(a, b) for a, b in zip(chain[:-1], chain[1:]))

    def subtree(self, i: int) -> set[int]:
        out, stack = set(), [i]
        while stack:
            k = stack.pop()
            out.add(k)
            stack.extend(self.children[k])
        return out


class _Builder:
    """Accumulates capsules (start, end, radii in H, kind, hull id, side) and virtual points."""

    def __init__(self, tree: _Tree) -> None:
        self.tree = tree
        self.rows: list[tuple[int, int, float, float, str, int, str]] = []
        self.virtuals: list[tuple[tuple[int, ...], tuple[float, ...]]] = []
        self.pushes: list[tuple[tuple[int, int, int, int], float]] = []  # per virtual point, distance in H

    def add(self, a: int, b: int, r0: float, r1: float, kind: str, hull: int, side: str) -> None:
        self.rows.append((a, b, r0, r1, kind, hull, side))

    def virtual(self, base: int, *moves: tuple[int, float],
                push: tuple[tuple[int, int, int, int], float] = ((0, 0, 0, 0), 0.0)) -> int:
        """Index of the virtual point ``p_base + Σ t_k (p_k − p_base)`` for ``moves = ((k, t_k), ...)``, moved
        ``push[1]`` heights along the unit normal of the real points ``push[0] = (a, b, c, d)``."""
        idx = [base] + [k for k, _ in moves] + [base] * (2 - len(moves))
        w = [1.0 - sum(t for _, t in moves)] + [float(t) for _, t in moves] + [0.0] * (2 - len(moves))
        self.virtuals.append((tuple(idx), tuple(w)))
        self.pushes.append((tuple(push[0]), float(push[1])))
        return self.tree.P + len(self.virtuals) - 1

    def segment(self, chain: list[int], profile: tuple[float, ...], kind: str, hull: int, side: str,
                ball_if_empty: tuple[float, float] | None = None) -> None:
        """Each real bone of ``chain`` as a capsule; radii follow ``profile`` (evenly spaced control values
        from the chain's start to its end) by path length."""
        t = self.tree
        total = t.length(chain)
        if total < _MIN_BONE:
            if ball_if_empty is not None:
                self.add(chain[-1], chain[-1], ball_if_empty[0], ball_if_empty[1], kind, hull, side)
            return

        def radius(run: float) -> float:
            x = min(max(run / total, 0.0), 1.0) * (len(profile) - 1)
            k = min(int(x), len(profile) - 2)
            return profile[k] + (profile[k + 1] - profile[k]) * (x - k)

        run = 0.0
        for a, b in zip(chain[:-1], chain[1:]):
            d = t.dist(a, b)
            if d >= _MIN_BONE:
                self.add(a, b, radius(run), radius(run + d), kind, hull, side)
            run += d


def _find_legs(t: _Tree) -> tuple[list[int], list[int]]:
    order = sorted(t.leaves, key=lambda i: (float(t.h[i]), i))
    if not order:
        raise ValueError("skeleton has no leaves")
    l1 = order[0]
    for l2 in order[1:]:
        p = t.path(l1, l2)
        lca = min(p, key=lambda k: len(t.ancestors(k)))
        if t.length(t.path(lca, l1)) >= 0.3 and t.length(t.path(lca, l2)) >= 0.3:
            return t.path(lca, l1), t.path(lca, l2)
    raise ValueError(f"could not find two legs (two low chains >= 0.3 height apart) in skeleton {t.names}")


def _split_leg(t: _Tree, chain: list[int]) -> tuple[int, int, int]:
    """Indices (in chain) of hip, knee, ankle."""
    long = [i for i in range(len(chain) - 1)
            if t.dist(chain[i], chain[i + 1]) >= 0.15
            and float(t.h[chain[i]] - t.h[chain[i + 1]]) >= 0.6 * t.dist(chain[i], chain[i + 1])]
    if not long:
        raise ValueError(f"leg chain {[t.names[c] for c in chain]} has no long downward bone (thigh/shin)")
    hip, ankle = long[0], long[-1] + 1
    inner = list(range(hip + 1, ankle))
    if not inner:
        return hip, ankle, ankle
    half = 0.5 * t.length(chain[hip:ankle + 1])
    knee = min(inner, key=lambda i: abs(t.length(chain[hip:i + 1]) - half))
    return hip, knee, ankle


def _find_arms(t: _Tree, spine: list[int], excluded: set[int]) -> list[list[int]]:
    on_spine = set(spine)
    cand = []
    for leaf in t.leaves:
        if leaf in excluded or leaf in on_spine:
            continue
        path = t.path(spine[-1], leaf)
        branch = [k for k in path if k in on_spine][-1]
        chain = path[path.index(branch):]
        cand.append((t.dist(branch, leaf), leaf, chain))
    cand.sort(key=lambda c: (-c[0], c[1]))
    plain = [c for c in cand if not _THUMB.search(t.names[c[1]])]
    pool = plain if plain else cand
    arms = []
    for reach, leaf, chain in pool:
        if reach < 0.2:
            break
        if not arms:
            arms.append(chain)
        elif t.length(t.path(arms[0][-1], leaf)) >= 0.3:
            arms.append(chain)
            break
    if len(arms) != 2:
        raise ValueError(f"could not find two arms (chains reaching >= 0.2 height off the spine) in skeleton "
                         f"{t.names}")
    return arms


def _split_arm(t: _Tree, chain: list[int]) -> tuple[int, int, int]:
    """Indices (in chain) of shoulder, elbow, wrist."""
    n = len(chain)
    total = t.length(chain)
    if n < 3 or total <= 0:
        raise ValueError(f"arm chain {[t.names[c] for c in chain]} is too short to hold an elbow")
    inner = range(1, n - 1)
    named = [i for i in inner if _ELBOW.search(t.names[chain[i]])
             and 0.3 <= t.length(chain[:i + 1]) / total <= 0.85]
    if named:
        elbow = named[0]
    else:
        elbow = min(inner, key=lambda i: abs(t.length(chain[i:]) - 0.42 * total))
    shoulder = 0
    for i in range(elbow - 1, -1, -1):
        if t.dist(chain[i], chain[i + 1]) >= _MIN_BONE:
            shoulder = i
            break
    wrist = n - 1
    for i in range(elbow, n - 1):
        if t.dist(chain[i], chain[i + 1]) >= _MIN_BONE:
            wrist = i + 1
            break
    return shoulder, elbow, wrist


def _shaped_radii(shape: BodyShape | None, outfit: Outfit | None) -> dict[str, tuple[float, ...]]:
    """:data:`RADII` under a body shape and an outfit's loose trousers / coat / clothing ease / shoes (``RADII``
    itself when plain).

    Trunk corners grow additively (0.11 H of shoulder-corner radius per unit of ``shoulders``, 0.08 H of
    hip-corner radius per unit of ``hips``), so that ``shoulders`` and ``hips`` move the trunk's outline by
    about their anthropometric spans (biacromial breadth ≈ 0.23 H, hip breadth ≈ 0.21 H); the other radii scale.
    """
    loose = outfit is not None and outfit.legwear == "loose"
    coat = outfit is not None and outfit.coat > 0
    ease = float(outfit.ease) if outfit is not None else 0.0
    shoes = float(outfit.shoes) if outfit is not None else 0.0
    if (shape is None or shape.is_default()) and not loose and not coat and ease == 0.0 and shoes == 0.0:
        return RADII
    s = shape if shape is not None else BodyShape()
    mult = {"pelvis": s.hips, "torso": s.girth, "clavicle": s.shoulders, "neck": s.girth ** 0.5, "head": s.head,
            "thigh": s.limbs, "shin": s.limbs, "foot": s.limbs ** 0.5, "upper_arm": s.limbs, "forearm": s.limbs,
            "hand": s.limbs ** 0.5, "hand_ball": s.limbs ** 0.5, "hip_corner": 1.0, "shoulder_corner": 1.0}
    R = {k: tuple(r * mult[k] / s.height for r in v) for k, v in RADII.items()}
    R["hip_corner"] = tuple((r + 0.08 * (s.hips - 1.0)) / s.height for r in RADII["hip_corner"])
    R["shoulder_corner"] = tuple((r + 0.11 * (s.shoulders - 1.0)) / s.height for r in RADII["shoulder_corner"])
    if loose:  # straight trouser legs: as wide at the ankle as at the knee
        k = outfit.looseness
        R["thigh"] = (R["thigh"][0] * k, R["thigh"][1] * k)
        R["shin"] = (R["thigh"][1], R["thigh"][1] * 0.95)
    if coat:  # sleeves and a thicker trunk
        k = outfit.looseness
        for part in ("upper_arm", "forearm"):
            R[part] = tuple(r * k for r in R[part])
    if ease > 0:  # clothes over the trunk, arms and legs (not the head, neck or hands)
        for part in _CLOTHED:
            R[part] = tuple(r + ease for r in R[part])
    if shoes > 0:
        R["foot"] = tuple(r + shoes for r in R["foot"])
    return R


#: the parts an outfit's ``ease`` (clothing thickness) widens
_CLOTHED = ("pelvis", "torso", "clavicle", "hip_corner", "shoulder_corner", "thigh", "shin", "upper_arm", "forearm")


def _dress(bld: "_Builder", outfit: Outfit, R: dict, *, legs, leg_parts, arms, hips, shoulders, spine, neck, base,
           top, L, L_crown, fwd, side_of) -> None:
    """Add the outfit's capsules (lengths in statures H).

    * skirt / dress (hull group 1, kind ``"cloth"``): the two hip points (hip-corner radius × 1.1) and two hem
      points ``hem`` of the way down each leg (hip → knee → ankle, by length) with radius ``flare``, all six
      pairs: the row-convex fill closes the gap between the legs down to the hem, and follows the stride.
    * coat (hull group 2): the shoulder corners (× 1.15) and hem points ``coat`` of the way down the legs
      (radius the larger of 1.25 hip corners and 0.8 ``flare``), all six pairs, plus the spine pelvis → neck
      base (torso radius × 1.1) for the coat's depth.
    * hair (kind ``"hair"``, alone): points on the head's line (head base → crown) pushed backwards along the
      trunk's normal ``(shoulder_r − shoulder_l) × (neck base − pelvis)`` (its sign fixed in the rest pose so
      that a positive push is to the back): long hair (crown → ``hair_length`` below it, ending on the upper
      back), a bun (a ball behind the crown), a ponytail (a thin capsule hanging behind the head).
    * bags (kind ``"bag"``, alone): a handbag continues the forearm beyond the wrist; a shoulder bag sits
      outside a hip; a backpack lies along the upper spine, pushed behind the trunk.
    """
    t = bld.tree
    side_hip = {s: p for p, s in hips}
    other = {"left": "right", "right": "left"}

    def leg_point(leg, parts, frac: float) -> int:
        hip, knee, ankle = (leg[i] for i in parts)
        l1, l2 = t.dist(hip, knee), t.dist(knee, ankle)
        run = min(frac * (l1 + l2), l1 + l2 - outfit.flare)  # a hem disc stays above the sole
        if knee == ankle or l2 <= 0 or run <= l1:
            return bld.virtual(hip, (knee, run / max(l1, 1e-9)))
        return bld.virtual(knee, (ankle, (run - l1) / l2))

    def group(nodes: list[tuple[int, float, str]], hull: int) -> None:
        for i in range(len(nodes)):
            for j in range(i + 1, len(nodes)):
                (pa, ra, sa), (pb, rb, sb) = nodes[i], nodes[j]
                bld.add(pa, pb, ra, rb, "cloth", hull, sa if sa == sb else "center")

    legs_by_side = [(leg, parts, side_of(leg)) for leg, parts in zip(legs, leg_parts)]
    if outfit.legwear == "skirt":
        nodes = [(p, R["hip_corner"][0] * 1.1, s) for p, s in hips]
        nodes += [(leg_point(leg, parts, outfit.hem), outfit.flare, s) for leg, parts, s in legs_by_side]
        group(nodes, 1)
    if outfit.coat > 0:
        nodes = [(p, R["shoulder_corner"][0] * 1.15, s) for p, s in shoulders]
        hem_r = max(R["hip_corner"][0] * 1.25, 0.8 * outfit.flare)  # the hips lie inside shoulders-to-hem
        nodes += [(leg_point(leg, parts, outfit.coat), hem_r, s) for leg, parts, s in legs_by_side]
        group(nodes, 2)
        bld.add(spine[0], spine[neck], R["torso"][0] * 1.1, R["torso"][2] * 1.1, "cloth", 2, "center")

    # the trunk's backward normal: n = (p_b - p_a) x (p_d - p_c), signed in the rest pose
    sh_pts = {side_of(arm): arm[_split_arm(t, arm)[0]] for arm in arms}
    a, b = sh_pts.get("right", arms[0][0]), sh_pts.get("left", arms[1][0])
    frame = (a, b, spine[0], spine[neck])
    n = torch.linalg.cross(t.pos[b] - t.pos[a], t.pos[spine[neck]] - t.pos[spine[0]], dim=0)
    back = -1.0 if float((n * fwd).sum()) > 0 else 1.0

    def head_point(below_crown: float, push: float) -> int:
        return bld.virtual(spine[base], (top, (L_crown - below_crown) / L), push=(frame, back * push))

    r_crown = R["head"][1]
    if outfit.hair == "long":
        bld.add(head_point(r_crown, 0.012), head_point(outfit.hair_length, 0.045), r_crown * 1.08, 0.05,
                "hair", -1, "center")
    elif outfit.hair == "bun":
        p = head_point(0.035, r_crown + 0.01)
        bld.add(p, p, 0.028, 0.028, "hair", -1, "center")
    elif outfit.hair == "ponytail":
        bld.add(head_point(0.04, r_crown + 0.01), head_point(0.04 + 0.8 * outfit.hair_length, r_crown + 0.03),
                0.02, 0.013, "hair", -1, "center")

    size = outfit.bag_size
    if outfit.bag == "backpack":
        r = 0.02 + size
        push = back * (R["torso"][2] + 0.8 * r)
        p1 = bld.virtual(spine[0], (spine[neck], 0.85), push=(frame, push))
        p2 = bld.virtual(spine[0], (spine[neck], 0.35), push=(frame, push))
        bld.add(p1, p2, r, r, "bag", -1, "center")
    elif outfit.bag == "handbag":
        arm = next((a for a in arms if side_of(a) == outfit.bag_side), arms[0])
        _, el, wr = _split_arm(t, arm)
        p1 = bld.virtual(arm[wr], (arm[el], -0.3))
        p2 = bld.virtual(arm[wr], (arm[el], -0.8))
        bld.add(p1, p2, size, 0.9 * size, "bag", -1, outfit.bag_side)
    elif outfit.bag == "shoulder_bag":
        s = outfit.bag_side if outfit.bag_side in side_hip else hips[0][1]
        hip = side_hip[s]
        opp = side_hip.get(other[s], hips[-1][0])
        leg, parts, _ = next((x for x in legs_by_side if x[2] == s), legs_by_side[0])
        knee = leg[parts[1]]
        p1 = bld.virtual(hip, (opp, -0.55), (knee, 0.05))
        p2 = bld.virtual(hip, (opp, -0.55), (knee, 0.35))
        bld.add(p1, p2, size, size, "bag", -1, s)


def body_model(skeleton, *, build: float = 1.0, shape: BodyShape | None = None,
               outfit: Outfit | None = None) -> BodyModel:
    """Capsule body for a skeleton, by the classification rule in the module docstring.

    Args:
        skeleton: a :class:`torchsil.mocap.skeleton.Skeleton` (any of CMU, SFU, GAMES-105, DeepMimic, ...).
        build: multiplies every radius (girth); 1.0 is an average adult.
        shape: per-part radius multipliers (:class:`torchsil.render.variation.BodyShape`); ``None``: all 1.
        outfit: clothing and accessories added as capsules of kinds ``"cloth"``, ``"hair"``, ``"bag"`` (see
            :func:`_dress`); ``None``: none. ``shape=None, outfit=None`` gives exactly the plain body.

    Returns:
        the body model; radii in skeleton units (fractions of ``skeleton.height()`` × ``build``).

    Example:
        >>> from torchsil.mocap.skeleton import Skeleton
        >>> off = torch.tensor([[0, 1.0, 0], [0.1, 0, 0], [0, -0.45, 0], [0, -0.45, 0], [-0.1, 0, 0],
        ...                     [0, -0.45, 0], [0, -0.45, 0], [0, 0.3, 0], [0, 0.15, 0], [0.15, 0, 0],
        ...                     [0.25, 0, 0], [-0.15, 0, 0], [-0.25, 0, 0]], dtype=torch.float64)
        >>> sk = Skeleton(("hips", "lhip", "lknee", "lankle", "rhip", "rknee", "rankle", "chest", "neck",
        ...                "lshoulder", "lelbow", "rshoulder", "relbow"), (-1, 0, 1, 2, 0, 4, 5, 0, 7, 7, 9, 7, 11),
        ...               off, ("ZXY",) * 13, {j: torch.tensor(e, dtype=torch.float64) for j, e in
        ...               ((3, [0, 0, 0.15]), (6, [0, 0, 0.15]), (8, [0, 0.2, 0]), (10, [0.25, 0, 0]),
        ...                (12, [-0.25, 0, 0]))})
        >>> body = body_model(sk)
        >>> body.count("thigh"), body.count("forearm"), body.count("head")
        (2, 2, 1)
    """
    _check_body_args(skeleton, build, shape, outfit)
    R = _shaped_radii(shape, outfit)
    t = _Tree(skeleton)
    if not t.H > 0:
        raise ValueError(f"'skeleton' has zero rest height; cannot size a body (joints {t.names})")
    parts = _find_parts(t)
    facing = _Facing.of(t, parts)
    bld = _Builder(t)
    hips = _add_legs(bld, R, parts, facing.side_of)
    shoulders, shoulder_h = _add_arms(bld, R, parts.arms, hips, facing.side_of)
    head = _add_spine_and_head(bld, R, parts, hips, shoulder_h)
    _add_trunk_hull(bld, R, hips, shoulders)
    if outfit is not None and not outfit.is_plain():
        _dress(bld, outfit, R, legs=parts.legs, leg_parts=parts.leg_parts, arms=parts.arms, hips=hips,
               shoulders=shoulders, spine=parts.spine, neck=head.neck, base=head.base, top=parts.top, L=head.L,
               L_crown=head.L_crown, fwd=facing.fwd, side_of=facing.side_of)
    return _assemble(bld, build, pelvis=parts.pelvis, stature=head.stature)


def _check_body_args(skeleton, build: float, shape: BodyShape | None, outfit: Outfit | None) -> None:
    """:func:`body_model`'s argument contract."""
    from torchsil.mocap.skeleton import Skeleton

    if not isinstance(skeleton, Skeleton):
        raise TypeError(f"'skeleton' must be a torchsil.mocap.skeleton.Skeleton, got {type(skeleton).__name__} instead")
    check_param("build", build, kind=(int, float), low=0.0, low_open=True)
    if shape is not None and not isinstance(shape, BodyShape):
        raise TypeError(f"'shape' must be a torchsil.render.variation.BodyShape or None, "
                        f"got {type(shape).__name__} instead")
    if outfit is not None and not isinstance(outfit, Outfit):
        raise TypeError(f"'outfit' must be a torchsil.render.variation.Outfit or None, "
                        f"got {type(outfit).__name__} instead")


class _Parts(NamedTuple):
    """The skeleton's body parts by the classification rule (module docstring, rules 1-3): the leg chains and
    their (hip, knee, ankle) positions on them, the pelvis point, the spine (pelvis → top), the top and the arm
    chains."""

    legs: list[list[int]]
    leg_parts: list[tuple[int, int, int]]
    pelvis: int
    spine: list[int]
    top: int
    arms: list[list[int]]


def _find_parts(t: "_Tree") -> _Parts:
    """The legs, the head's top, the spine and the arms of the skeleton (module docstring, rules 1-3)."""
    legs = _find_legs(t)
    pelvis = legs[0][0]
    leg_sub = set().union(*(t.subtree(leg[1]) for leg in legs))
    upper = [i for i in t.leaves if i not in leg_sub]
    if not upper:
        raise ValueError(f"no head: every leaf of skeleton {t.names} is on a leg")
    top = max(upper, key=lambda i: (float(t.h[i]), -i))
    spine = t.path(pelvis, top)
    arms = _find_arms(t, spine, leg_sub)
    leg_parts = [_split_leg(t, leg) for leg in legs]
    return _Parts(legs=legs, leg_parts=leg_parts, pelvis=pelvis, spine=spine, top=top, arms=arms)


@dataclass(frozen=True)
class _Facing:
    """Which way the body faces in the rest pose: forward = the mean horizontal ankle → toe direction (the
    azimuth convention's 'a' axis when the feet give none), left = up × forward; a chain's side is the side of
    the pelvis its mean point lies on."""

    tree: "_Tree"
    fwd: Tensor  # [3] float64, not normalised
    left_vec: Tensor  # [3] float64, unit
    root_pos: Tensor  # [3] the pelvis point

    @classmethod
    def of(cls, t: "_Tree", parts: _Parts) -> "_Facing":
        fwd = torch.zeros(3, dtype=torch.float64)
        for leg, (_, _, ankle) in zip(parts.legs, parts.leg_parts):
            d = t.pos[leg[-1]] - t.pos[leg[ankle]]
            d[t.up] = 0
            fwd += d
        a_axis = {1: 2, 2: 0}[t.up]  # the azimuth convention's 'a' axis (characters usually face it)
        if float(fwd.norm()) < 1e-9:
            fwd = torch.zeros(3, dtype=torch.float64)
            fwd[a_axis] = 1.0
        up_vec = torch.zeros(3, dtype=torch.float64)
        up_vec[t.up] = 1.0
        left_vec = torch.linalg.cross(up_vec, fwd / fwd.norm(), dim=0)
        return cls(tree=t, fwd=fwd, left_vec=left_vec, root_pos=t.pos[parts.pelvis])

    def side_of(self, chain: list[int]) -> str:
        off = float(((self.tree.pos[chain].mean(0) - self.root_pos) * self.left_vec).sum())
        return "left" if off > 0 else "right"


def _add_legs(bld: "_Builder", R: dict, parts: _Parts, side_of) -> list[tuple[int, str]]:
    """Each leg's pelvis, thigh, shin and foot capsules; returns the trunk's hip corners (hip point, side)."""
    hips: list[tuple[int, str]] = []
    for leg, (hip, knee, ankle) in zip(parts.legs, parts.leg_parts):
        side = side_of(leg)
        bld.segment(leg[: hip + 1], R["pelvis"], "pelvis", 0, side)
        if knee == ankle:
            bld.segment(leg[hip: ankle + 1], (R["thigh"][0], R["shin"][1]), "thigh", -1, side)
        else:
            bld.segment(leg[hip: knee + 1], R["thigh"], "thigh", -1, side)
            bld.segment(leg[knee: ankle + 1], R["shin"], "shin", -1, side)
        bld.segment(leg[ankle:], R["foot"], "foot", -1, side, ball_if_empty=R["foot"])
        hips.append((leg[hip], side))
    return hips


def _add_arms(bld: "_Builder", R: dict, arms: list[list[int]], hips: list[tuple[int, str]], side_of
              ) -> tuple[list[tuple[int, str]], list[float]]:
    """Each arm's clavicle, upper arm, forearm and hand capsules; returns the trunk's shoulder corners (virtual
    point, side) and the shoulders' heights."""
    t = bld.tree
    shoulders: list[tuple[int, str]] = []
    shoulder_h = []
    for arm in arms:
        side = side_of(arm)
        sh, el, wr = _split_arm(t, arm)
        bld.segment(arm[: sh + 1], R["clavicle"], "torso", 0, side)
        bld.segment(arm[sh: el + 1], R["upper_arm"], "upper_arm", -1, side)
        bld.segment(arm[el: wr + 1], R["forearm"], "forearm", -1, side)
        bld.segment(arm[wr:], R["hand"], "hand", -1, side, ball_if_empty=R["hand_ball"])
        # trunk corner: a fifth of the way in along the clavicle's last real bone, its radius below the joint
        inner = next((i for i in range(sh - 1, -1, -1) if t.dist(arm[i], arm[sh]) >= _MIN_BONE), None)
        hip_pt = next(p for p, s in hips if s == side) if any(s == side for _, s in hips) else hips[0][0]
        moves = [(hip_pt, R["shoulder_corner"][0] / max(t.dist(arm[sh], hip_pt), 1e-6))]
        if inner is not None:
            moves.append((arm[inner], 0.2))
        shoulders.append((bld.virtual(arm[sh], *moves), side))
        shoulder_h.append(float(t.h[arm[sh]]))
    return shoulders, shoulder_h


class _Head(NamedTuple):
    """Where the spine is cut (indices into it: the neck base, the head base), the head line's length ``L`` (head
    base → top) and the crown's distance along it ``L_crown``, and the stature (statures H)."""

    neck: int
    base: int
    L: float
    L_crown: float
    stature: float


def _add_spine_and_head(bld: "_Builder", R: dict, parts: _Parts, hips: list[tuple[int, str]],
                        shoulder_h: list[float]) -> _Head:
    """The spine's capsules, pelvis → neck base (torso) → head base (neck), and the head (module docstring, rule
    4)."""
    t, spine, top = bld.tree, parts.spine, parts.top
    n = len(spine)
    base = next((i for i in range(n - 2, -1, -1) if t.length(spine[i:]) >= 0.05), 0)
    if base == 0 and n > 2:
        base = n - 2
    h_sh = sum(shoulder_h) / len(shoulder_h)
    neck = next((i for i in range(base - 1, -1, -1) if float(t.h[spine[i]]) <= h_sh + 0.01), 0)
    bld.segment(spine[: neck + 1], R["torso"], "torso", 0, "center")
    bld.segment(spine[neck: base + 1], R["neck"], "neck", -1, "center")
    # head: a capsule on the head bone's line whose outline spans 0.135 statures below the crown; the crown is
    # the head tip, or higher when the legs say the person is taller (CMU's head end site is mid-skull)
    hip_h = sum(float(t.h[p]) for p, _ in hips) / len(hips)
    stature = min(max(1.0, _STATURE_PER_HIP * hip_h), 1.0 + _HEAD)  # raise the crown by a head at most
    L = max(t.dist(spine[base], top), 0.02)
    L_crown = L + stature - 1.0
    r_chin, r_crown = R["head"]
    chin = bld.virtual(spine[base], (top, (L_crown - _HEAD * stature + r_chin) / L))
    crown = bld.virtual(spine[base], (top, (L_crown - r_crown) / L))
    bld.add(chin, crown, r_chin, r_crown, "head", -1, "center")
    if (L_crown - _HEAD * stature + r_chin) / L > 0:  # chin beyond the head joint: the neck reaches it
        bld.add(spine[base], chin, R["neck"][1], R["neck"][1], "neck", -1, "center")
    return _Head(neck=neck, base=base, L=L, L_crown=L_crown, stature=stature)


def _add_trunk_hull(bld: "_Builder", R: dict, hips: list[tuple[int, str]], shoulders: list[tuple[int, str]]) -> None:
    """The trunk: a capsule between every pair of its hip and shoulder corners (hull group 0)."""
    corners = [(p, R["hip_corner"][0], s) for p, s in hips] + [(p, R["shoulder_corner"][0], s) for p, s in shoulders]
    for i in range(len(corners)):
        for j in range(i + 1, len(corners)):
            (pa, ra, sa), (pb, rb, sb) = corners[i], corners[j]
            bld.add(pa, pb, ra, rb, "torso", 0, sa if sa == sb else "center")


def _assemble(bld: "_Builder", build: float, *, pelvis: int, stature: float) -> BodyModel:
    """The :class:`BodyModel` of the builder's capsules and virtual points, radii and pushes in skeleton units."""
    t, rows = bld.tree, bld.rows
    scale = t.H * float(build)
    f64 = dict(dtype=torch.float64)
    return BodyModel(
        start=torch.tensor([r[0] for r in rows], dtype=torch.long),
        end=torch.tensor([r[1] for r in rows], dtype=torch.long),
        radius_start=torch.tensor([r[2] for r in rows], **f64) * scale,
        radius_end=torch.tensor([r[3] for r in rows], **f64) * scale,
        kinds=tuple(r[4] for r in rows),
        hull=torch.tensor([r[5] for r in rows], dtype=torch.long),
        sides=tuple(r[6] for r in rows),
        virtual_index=torch.tensor([i for i, _ in bld.virtuals], dtype=torch.long).reshape(-1, 3),
        virtual_weight=torch.tensor([w for _, w in bld.virtuals], **f64).reshape(-1, 3),
        num_points=t.P,
        centre_drop=(float(t.h[pelvis]) - 0.5 * stature) * t.H,
        stature=stature * t.H,
        **({} if not any(d for _, d in bld.pushes) else dict(
            virtual_push_index=torch.tensor([a for a, _ in bld.pushes], dtype=torch.long).reshape(-1, 4),
            virtual_push=torch.tensor([d for _, d in bld.pushes], **f64) * t.H)),
    )


def body_points(motion) -> Tensor:
    """World positions of every body point per frame: joints, then end sites (``sorted(end_sites)`` order).

    Args:
        motion: a :class:`torchsil.mocap.motion.Motion`.

    Returns:
        points in file units, in the motion's dtype and device.

    Shape:
        ``[T, J + E, 3]``.
    """
    from torchsil.mocap.motion import Motion

    if not isinstance(motion, Motion):
        raise TypeError(f"'motion' must be a torchsil.mocap.motion.Motion, got {type(motion).__name__} instead")
    R, p = motion.global_transforms()  # [T, J, 3, 3], [T, J, 3]
    sites = motion.skeleton.end_sites
    if not sites:
        return p
    idx = torch.tensor(list(sites), device=p.device)
    off = torch.stack([o.to(device=p.device, dtype=p.dtype) for o in sites.values()], dim=0)  # [E, 3]
    ends = p[:, idx] + (R[:, idx] @ off[None, :, :, None]).squeeze(-1)
    return torch.cat((p, ends), dim=1)
