"""Batched capsule silhouette rasteriser: 3D body points + a :class:`~torchsil.render.body.BodyModel` → masks.

The stand-in for the paper's POSER renders (Agarwal & Triggs 2004, §5: training silhouettes rendered from
motion capture). Each capsule is drawn as its perspective image, a 2D *tapered capsule*: the convex hull of
the two discs centred at the projected end points with radii ``r · f / depth`` (``f`` the focal length in
pixels). Capsules sharing a non-negative ``body.hull`` id (the trunk) are drawn as one *row-convex* shape:
on each image row, everything from the leftmost to the rightmost point any member covers. When the members
include every pair of a set of discs this is exactly the discs' convex hull (each boundary point of the
hull of n discs lies on the hull of some pair); :func:`torchsil.render.body.body_model` includes all six pairs of
the trunk's four corners, so the trunk is wide from the front and narrow from the side.

Algorithm (exact for those 2D shapes, vectorised over poses × capsules × image rows): a convex shape meets
an image row in one interval. For the hull of two discs the interval's ends lie on the two circles or on the
two outer tangent segments, so the row span is the hull of the two discs' row spans and the tangent
segments' crossings; a group's row span is the hull of its members' spans. Spans become pixels with a difference array
(+1 at the first covered column, −1 after the last) and a cumulative sum along the row. A pixel is inside
when its centre ``(i + 0.5, j + 0.5)`` is inside a shape (boundary included).

Cost: ``O(B · S · H)`` span maths + ``O(B · H · W)`` for the cumulative sum, chunked over poses.
"""
from __future__ import annotations

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape
from torchsil.render.camera import Camera, focal_length_px, project
from torchsil.runtime.conventions import AXIS_INDEX

__all__ = ["project_capsules", "capsule_row_spans", "fill_row_spans", "render_silhouettes", "standing_centre"]

_NEAR = 0.05  # capsules with an end closer than this many body heights to the camera plane are dropped


def _check_body(body, num_points: int) -> None:
    from torchsil.render.body import BodyModel  # local import: body.py imports nothing from here, keep it one-way

    if not isinstance(body, BodyModel):
        raise TypeError(f"'body' must be a torchsil.render.body.BodyModel, got {type(body).__name__} instead")
    if body.num_points is not None:
        if num_points != body.num_points:
            raise ValueError(f"'points' must have the body's {body.num_points} points per pose (joints then end "
                             f"sites), got {num_points} instead")
    elif body.num_capsules and int(torch.maximum(body.start, body.end).max()) >= num_points:
        raise ValueError(f"'body' refers to point {int(torch.maximum(body.start, body.end).max())} but "
                         f"'points' has only {num_points} points per pose (joints then end sites)")


def standing_centre(points: Tensor, body, up: str) -> Tensor:
    """A camera target that centres a standing body in the image: the root lowered by ``body.centre_drop``.

    The default target, the root, sits 0.55–0.65 of the way up a body (CMU's hips are high), so with
    ``fill = 0.8`` CMU feet can leave the image; this target puts the middle of the standing body (sole to
    crown, rest pose) at the image centre and moves with the root.

    Args:
        points: body points per pose (joints then end sites); point 0 is the root.
        body: the body model (:func:`torchsil.render.body.body_model`).
        up: world vertical axis, ``"y"`` or ``"z"``.

    Returns:
        targets in ``points``' dtype and device.

    Shape:
        points ``[B, P, 3]`` → ``[B, 3]``.
    """
    check_shape(points, "points", ["B", "P", 3])
    _check_body(body, points.shape[1])
    check_param("up", up, choices=("y", "z"))
    target = points[:, 0].clone()
    target[:, AXIS_INDEX[up]] -= float(body.centre_drop)
    return target


def project_capsules(points: Tensor, body, azimuth_deg: Tensor, *, camera: Camera = Camera(), up: str = "y",
                     height: float, target: Tensor | None = None
                     ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Project each capsule to its 2D tapered capsule (end centres in pixels, end radii in pixels).

    Args:
        points: body points per pose (joints then end sites, world units): see :func:`torchsil.render.body.body_points`.
        body: the capsule model.
        azimuth_deg: camera azimuth per pose, degrees (convention: :mod:`torchsil.render.camera`).
        camera: the camera model.
        up: world vertical axis, ``"y"`` or ``"z"``.
        height: body height in world units (camera distance and radii are in these units).
        target: the point each camera looks at; default the root ``points[:, 0]``.

    Returns:
        ``(a, b, ra, rb, visible)``: projected start and end centres, their radii ``r · f / depth`` in
        pixels, and whether both ends lie in front of the near plane (``0.05 · height`` from the camera) and
        are finite. Invisible capsules carry zeros.

    Shape:
        points ``[B, P, 3]``, azimuth_deg ``[B]``, target ``[B, 3]`` → a, b ``[B, S, 2]``; ra, rb, visible ``[B, S]``.
    """
    dims = check_shape(points, "points", ["B", "P", 3])
    check_shape(azimuth_deg, "azimuth_deg", [dims["B"]])
    _check_body(body, dims["P"])
    check_param("height", height, kind=(int, float), low=0.0, low_open=True)
    if target is None:
        target = points[:, 0]
    check_shape(target, "target", [dims["B"], 3])
    uv, depth = project(body.expand_points(points), target, azimuth_deg, camera, up, height)  # [B, P+V, *]
    start = body.start.to(points.device)
    end = body.end.to(points.device)
    f = focal_length_px(camera)
    near = _NEAR * float(height)
    da, db = depth[:, start], depth[:, end]  # [B, S]
    a, b = uv[:, start], uv[:, end]  # [B, S, 2]
    visible = (da > near) & (db > near) & torch.isfinite(a).all(-1) & torch.isfinite(b).all(-1)
    rs = body.radius_start.to(device=points.device, dtype=points.dtype)
    re = body.radius_end.to(device=points.device, dtype=points.dtype)
    one = torch.ones_like(da)
    ra = torch.where(visible, rs * f / torch.where(visible, da, one), torch.zeros_like(da))
    rb = torch.where(visible, re * f / torch.where(visible, db, one), torch.zeros_like(db))
    a = torch.where(visible[..., None], a, torch.zeros_like(a))
    b = torch.where(visible[..., None], b, torch.zeros_like(b))
    return a, b, ra, rb, visible


def capsule_row_spans(a: Tensor, b: Tensor, ra: Tensor, rb: Tensor, visible: Tensor, rows: Tensor
                      ) -> tuple[Tensor, Tensor]:
    """Exact horizontal span of each 2D tapered capsule (convex hull of two discs) on each image row.

    Args:
        a, b: disc centres (u, v) in pixels.
        ra, rb: disc radii in pixels (>= 0).
        visible: capsules to draw; the others get an empty span.
        rows: the ``v`` coordinates of the rows (pixel centres ``j + 0.5``).

    Returns:
        ``(lo, hi)``: the covered ``u`` interval per capsule and row; empty rows have ``lo = +inf``,
        ``hi = -inf``.

    Shape:
        a, b ``[B, S, 2]``; ra, rb, visible ``[B, S]``; rows ``[R]`` → lo, hi ``[B, S, R]``.
    """
    dims = check_shape(a, "a", ["B", "S", 2])
    check_shape(b, "b", [dims["B"], dims["S"], 2])
    for name, t in (("ra", ra), ("rb", rb), ("visible", visible)):
        check_shape(t, name, [dims["B"], dims["S"]])
    check_shape(rows, "rows", ["R"])
    y = rows.to(device=a.device, dtype=a.dtype)  # [R]
    ax, ay, bx, by = (t[..., None] for t in (a[..., 0], a[..., 1], b[..., 0], b[..., 1]))  # [B, S, 1]
    r1, r2 = ra[..., None], rb[..., None]
    inf = torch.tensor(float("inf"), device=a.device, dtype=a.dtype)

    def disc(cx: Tensor, cy: Tensor, r: Tensor) -> tuple[Tensor, Tensor]:
        dy = y - cy  # [B, S, R]
        w2 = r * r - dy * dy
        ok = w2 >= 0
        w = torch.sqrt(w2.clamp_min(0))
        return torch.where(ok, cx - w, inf), torch.where(ok, cx + w, -inf)

    lo_a, hi_a = disc(ax, ay, r1)
    lo_b, hi_b = disc(bx, by, r2)
    lo = torch.minimum(lo_a, lo_b)
    hi = torch.maximum(hi_a, hi_b)

    # outer tangent segments P1 = A + ra·m, P2 = B + rb·m with m = s·e ± c·n, s = (ra − rb)/L
    dx, dyy = bx - ax, by - ay
    L = torch.sqrt(dx * dx + dyy * dyy)
    has_hull = L > (r1 - r2).abs() * (1 + 1e-6) + 1e-9 * (r1 + r2 + 1)  # else one disc holds the other
    Ls = torch.where(has_hull, L, torch.ones_like(L))
    ex, ey = dx / Ls, dyy / Ls
    nx, ny = -ey, ex
    s = torch.where(has_hull, (r1 - r2) / Ls, torch.zeros_like(L))
    c = torch.sqrt((1 - s * s).clamp_min(0))
    for sign in (1.0, -1.0):
        mx, my = s * ex + sign * c * nx, s * ey + sign * c * ny
        px, py = ax + r1 * mx, ay + r1 * my
        qx, qy = bx + r2 * mx, by + r2 * my
        den = qy - py
        ok_den = has_hull & (den != 0)
        t = (y - py) / torch.where(ok_den, den, torch.ones_like(den))  # [B, S, R]
        ok = ok_den & (t >= 0) & (t <= 1)
        x = px + t * (qx - px)
        lo = torch.minimum(lo, torch.where(ok, x, inf))
        hi = torch.maximum(hi, torch.where(ok, x, -inf))
    vis = visible[..., None]
    return torch.where(vis, lo, inf), torch.where(vis, hi, -inf)


def fill_row_spans(lo: Tensor, hi: Tensor, width: int) -> Tensor:
    """Rasterise row spans: pixel ``(i, j)`` is set when ``lo[.., k, j] <= i + 0.5 <= hi[.., k, j]`` for some k.

    Args:
        lo, hi: per item and row, the covered ``u`` interval (empty when ``lo > hi``).
        width: image width W.

    Returns:
        masks (bool).

    Shape:
        lo, hi ``[B, K, R]`` → ``[B, R, W]``.
    """
    dims = check_shape(lo, "lo", ["B", "K", "R"])
    check_shape(hi, "hi", [dims["B"], dims["K"], dims["R"]])
    check_param("width", width, kind=int, low=1)
    B, K, R = lo.shape
    ok = lo <= hi  # [B, K, R] (False for NaN too)
    lo_c = torch.where(ok, lo, torch.zeros_like(lo)).clamp(-1.0, width + 1.0)
    hi_c = torch.where(ok, hi, torch.zeros_like(hi)).clamp(-2.0, width + 1.0)
    i0 = torch.ceil(lo_c - 0.5).long().clamp(0, width)  # first column whose centre is >= lo
    i1 = torch.floor(hi_c - 0.5).long().clamp(-1, width - 1)  # last column whose centre is <= hi
    ok = ok & (i0 <= i1)
    base = (torch.arange(B, device=lo.device)[:, None, None] * R
            + torch.arange(R, device=lo.device)[None, None, :]) * (width + 1)  # [B, 1, R]
    weight = ok.to(torch.int32).reshape(-1)
    diff = torch.zeros(B * R * (width + 1), dtype=torch.int32, device=lo.device)
    diff.scatter_add_(0, (base + i0).reshape(-1), weight)
    diff.scatter_add_(0, (base + i1 + 1).reshape(-1), -weight)
    cover = diff.view(B, R, width + 1).cumsum(dim=-1)[..., :width]
    return cover > 0


def _items(body, device: torch.device) -> tuple[Tensor, int] | None:
    """Map capsules to drawing items (one per capsule, one per hull group); None when all are alone."""
    hull = getattr(body, "hull", None)
    if hull is None or not bool((hull >= 0).any()):
        return None
    hull = hull.to(device)
    groups = torch.unique(hull[hull >= 0])  # sorted
    S = hull.numel()
    item = torch.empty(S, dtype=torch.long, device=device)
    alone = hull < 0
    item[alone] = torch.arange(int(alone.sum()), device=device)
    item[~alone] = int(alone.sum()) + torch.searchsorted(groups, hull[~alone])
    return item, int(alone.sum()) + groups.numel()


def render_silhouettes(points: Tensor, body, azimuth_deg: Tensor, *, camera: Camera = Camera(), up: str = "y",
                       height: float, target: Tensor | None = None, chunk: int = 256,
                       progress: bool = False) -> Tensor:
    """Render binary silhouettes of capsule bodies seen by a perspective camera at the given azimuths.

    Args:
        points: body points per pose, joints then end sites (:func:`torchsil.render.body.body_points`), world units.
        body: the capsule model (:func:`torchsil.render.body.body_model`).
        azimuth_deg: camera azimuth per pose, degrees (convention: :mod:`torchsil.render.camera`).
        camera: image size, distance (body heights), elevation and fill.
        up: world vertical axis, ``"y"`` or ``"z"``.
        height: body height in world units (:meth:`torchsil.mocap.skeleton.Skeleton.height`).
        target: the point each camera looks at; default the root ``points[:, 0]``.
        chunk: poses rasterised at once (bounds memory at about ``chunk · S · H · 40`` bytes).
        progress: show a tqdm bar over chunks.

    Returns:
        masks, True inside the body; row 0 at the top. Deterministic, on ``points``' device.

    Shape:
        points ``[B, P, 3]``, azimuth_deg ``[B]``, target ``[B, 3]`` → ``[B, H, W]`` bool.

    Example:
        >>> from torchsil.render.body import BodyModel
        >>> body = BodyModel(torch.tensor([0]), torch.tensor([1]), torch.tensor([0.1], dtype=torch.float64),
        ...                  torch.tensor([0.1], dtype=torch.float64), ("shin",))
        >>> pts = torch.tensor([[[0.0, -0.4, 0.0], [0.0, 0.4, 0.0]]], dtype=torch.float64)
        >>> masks = render_silhouettes(pts, body, torch.zeros(1), camera=Camera(image_size=(32, 32)), height=1.0,
        ...                            target=torch.zeros(1, 3, dtype=torch.float64))
        >>> masks.shape, int(masks.sum(-1).max()), int(masks.sum(-2).max())  # about 2·0.1·25.6 wide, 1.0·25.6 tall
        (torch.Size([1, 32, 32]), 6, 26)
    """
    dims = check_shape(points, "points", ["B", "P", 3])
    check_shape(azimuth_deg, "azimuth_deg", [dims["B"]])
    if not torch.is_floating_point(points):
        raise TypeError(f"'points' must be a floating-point tensor, got dtype {points.dtype} instead")
    if not isinstance(camera, Camera):
        raise TypeError(f"'camera' must be a torchsil.render.camera.Camera, got {type(camera).__name__} instead")
    check_param("up", up, choices=("y", "z"))
    check_param("height", height, kind=(int, float), low=0.0, low_open=True)
    check_param("chunk", chunk, kind=int, low=1)
    check_param("progress", progress, kind=bool)
    _check_body(body, dims["P"])
    if target is not None:
        check_shape(target, "target", [dims["B"], 3])
    B = dims["B"]
    H, W = camera.image_size
    out = torch.zeros(B, H, W, dtype=torch.bool, device=points.device)
    if B == 0 or body.num_capsules == 0:
        return out
    rows = torch.arange(H, device=points.device, dtype=points.dtype) + 0.5
    items = _items(body, points.device)
    starts = range(0, B, chunk)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="render", unit="chunk")
    for s0 in starts:
        sl = slice(s0, min(s0 + chunk, B))
        tgt = None if target is None else target[sl]
        a, b, ra, rb, vis = project_capsules(points[sl], body, azimuth_deg[sl], camera=camera, up=up,
                                             height=height, target=tgt)
        lo, hi = capsule_row_spans(a, b, ra, rb, vis, rows)  # [b, S, H]
        if items is not None:
            item, K = items
            idx = item[None, :, None].expand_as(lo)
            lo = lo.new_full((lo.shape[0], K, H), float("inf")).scatter_reduce(1, idx, lo, "amin")
            hi = hi.new_full((hi.shape[0], K, H), float("-inf")).scatter_reduce(1, idx, hi, "amax")
        out[sl] = fill_row_spans(lo, hi, W)
    return out
