"""Seeded silhouette corruptions: the segmentation errors of real background subtraction.

Agarwal & Triggs (2004) §2 choose a local, occlusion-tolerant descriptor because real silhouettes come with
holes, attached shadows and ragged edges (their test video used naive background subtraction). These
corruptions let the descriptor and tracker be tested against such errors with a known clean truth.

Every mode changes (adds or removes) ``round(strength · A)`` pixels of a mask whose body has ``A`` pixels, as
far as the mode has pixels to change, by one rule: each mode defines a random score per pixel (a normalised
distance to its random shapes) and flips the eligible pixels with the lowest scores (ties by raster order).
So the shapes grow together with ``strength`` and the changed area is exactly the requested fraction:

* ``"holes"``: 1–4 random ellipses centred on body pixels at least 2 px inside, removed from the body.
* ``"shadow"``: a flat blob on the ground line at the feet (the lowest body row), growing sideways from
  the feet along a random direction, added to the background.
* ``"ragged"``: 32 random round bites (erosion) and bumps (dilation) centred on boundary pixels, each
  reaching at most 0.12 of the image size.
* ``"bar"``: a near-vertical or near-horizontal bar (tilted up to 8°) through a random body pixel, removed.
* ``"none"``: a copy.

Randomness comes from a CPU ``torch.Generator`` seeded with ``seed``, so results are reproducible and the
same on every device; the input is never modified.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from torchsil._checks import check_param, check_shape

__all__ = ["MODES", "corrupt_silhouettes"]

MODES = ("none", "holes", "shadow", "ragged", "bar")

_MAX_HOLES = 4
_RAGGED_CENTRES = 32
_RAGGED_REACH = 0.12  # a bite or bump reaches at most this fraction of the image size from its centre
_CHUNK = 64  # masks per chunk for the [chunk, K, H, W] distance fields


def _random_pixels(mask: Tensor, u: Tensor) -> Tensor:
    """Pixel (column, row) centres of the ``floor(u · n)``-th set pixel of each mask (raster order).

    Shape: mask ``[B, H, W]``, u ``[B, K]`` in [0, 1) → ``[B, K, 2]`` (zeros for empty masks).
    """
    B, H, W = mask.shape
    flat = mask.reshape(B, -1)
    csum = flat.long().cumsum(1)  # [B, N]
    n = csum[:, -1:]  # [B, 1]
    k = torch.minimum((u * n).floor().long(), (n - 1).clamp_min(0)) + 1  # 1-based rank, [B, K]
    pos = torch.searchsorted(csum, k).clamp_max(H * W - 1)  # [B, K]
    return torch.stack(((pos % W).to(u.dtype) + 0.5, (pos // W).to(u.dtype) + 0.5), dim=-1)


def _flip_lowest(masks: Tensor, eligible: Tensor, score: Tensor, count: Tensor) -> Tensor:
    """Flip, per mask, the ``count`` eligible pixels with the lowest score (ties broken by raster order).

    Selection by a partial sort (``topk`` of the largest count in the batch); the pixels tied with each
    mask's threshold are taken in raster order until its count is reached.
    """
    B = masks.shape[0]
    s = torch.where(eligible, score, torch.full_like(score, float("inf"))).reshape(B, -1)  # [B, N]
    n = torch.minimum(count, eligible.reshape(B, -1).sum(1))  # [B]
    k_max = int(n.max()) if B else 0
    if k_max == 0:
        return masks.clone()
    lowest = torch.topk(s, k_max, dim=1, largest=False, sorted=True).values  # [B, k_max]
    thr = lowest.gather(1, (n - 1).clamp_min(0)[:, None])  # [B, 1]
    less = s < thr
    ties = (s == thr) & torch.isfinite(s)
    room = n[:, None] - less.sum(1, keepdim=True)
    flip = (less | (ties & (ties.long().cumsum(1) <= room))) & (n > 0)[:, None]
    return masks ^ flip.reshape(masks.shape)


def _grid(H: int, W: int, device: torch.device) -> tuple[Tensor, Tensor]:
    v = torch.arange(H, device=device, dtype=torch.float32)[:, None] + 0.5
    u = torch.arange(W, device=device, dtype=torch.float32)[None, :] + 0.5
    return u.expand(H, W), v.expand(H, W)


def _compact(mask: Tensor) -> tuple[Tensor, Tensor]:
    """Flat indices of each mask's set pixels, padded to the largest count: ``(index [B, M], valid [B, M])``."""
    B = mask.shape[0]
    flat = mask.reshape(B, -1)
    M = max(int(flat.sum(1).max()), 1)
    slot = torch.where(flat, flat.long().cumsum(1) - 1, torch.full_like(flat, M, dtype=torch.long))
    index = torch.zeros(B, M + 1, dtype=torch.long, device=mask.device)
    index.scatter_(1, slot, torch.arange(flat.shape[1], device=mask.device).expand(B, -1))
    valid = torch.arange(M, device=mask.device)[None, :] < flat.sum(1, keepdim=True)
    return index[:, :M], valid


def _holes(m: Tensor, g: torch.Generator) -> Tensor:
    B, H, W = m.shape
    dev = m.device
    K = _MAX_HOLES
    u0 = torch.rand(B, K, generator=g)
    n_holes = torch.randint(1, K + 1, (B,), generator=g)
    aspect = 1.0 + 1.5 * torch.rand(B, K, generator=g)  # semi-axis ratio
    theta = math.pi * torch.rand(B, K, generator=g)
    weight = 0.5 + torch.rand(B, K, generator=g)  # relative size
    interior = F.max_pool2d((~m).float()[:, None], 5, stride=1, padding=2)[:, 0] == 0  # >= 2 px inside
    interior = torch.where(interior.flatten(1).any(1)[:, None, None], interior, m)
    c = _random_pixels(interior, u0.to(dev))  # [B, K, 2]
    index, valid = _compact(m)  # the field is only needed on body pixels: [B, M]
    pu = (index % W).float() + 0.5
    pv = (index // W).float() + 0.5
    dx = pu[:, None] - c[..., 0, None]  # [B, K, M]
    dy = pv[:, None] - c[..., 1, None]
    cos, sin = torch.cos(theta).to(dev)[..., None], torch.sin(theta).to(dev)[..., None]
    a = (weight * aspect.sqrt()).to(dev)[..., None]  # equal-area ellipses scaled by weight
    b = (weight / aspect.sqrt()).to(dev)[..., None]
    d = torch.sqrt(((dx * cos + dy * sin) / a) ** 2 + ((-dx * sin + dy * cos) / b) ** 2)
    active = (torch.arange(K)[None, :] < n_holes[:, None]).to(dev)[..., None]
    d = torch.where(active, d, torch.full_like(d, float("inf"))).amin(1)  # [B, M]
    field = torch.full((B, H * W), float("inf"), device=dev)
    field.scatter_(1, index, torch.where(valid, d, torch.full_like(d, float("inf"))))
    # padded slots all point at pixel 0; write the real value of pixel 0 last so it wins
    field[:, 0] = torch.where(m.reshape(B, -1)[:, 0], d[:, 0], field[:, 0])
    return field.view(B, H, W)


def _shadow(m: Tensor, g: torch.Generator) -> Tensor:
    B, H, W = m.shape
    dev = m.device
    direction = torch.where(torch.rand(B, generator=g) < 0.5, -1.0, 1.0).to(dev)
    length = (0.1 + 0.5 * torch.rand(B, generator=g)).to(dev)  # along the ground, in body heights
    flat = (2.0 + 2.0 * torch.rand(B, generator=g)).to(dev)  # vertical distances count this much more
    rows = torch.arange(H, device=dev)
    any_row = m.any(-1)  # [B, H]
    bottom = torch.where(any_row, rows, torch.full_like(rows, -1)).amax(1)  # lowest body row
    top = torch.where(any_row, rows, torch.full_like(rows, H)).amin(1)
    body_h = (bottom - top + 1).clamp_min(1).float()
    feet = m & (rows[None, :, None] >= (bottom - 2)[:, None, None])  # the bottom three body rows
    cols = torch.arange(W, device=dev, dtype=torch.float32) + 0.5
    foot_u = (feet.float() * cols).sum((1, 2)) / feet.sum((1, 2)).clamp_min(1)
    end_u = foot_u + direction * length * body_h
    lo, hi = torch.minimum(foot_u, end_u), torch.maximum(foot_u, end_u)
    uu, vv = _grid(H, W, dev)
    dx = (lo[:, None, None] - uu).clamp_min(0) + (uu - hi[:, None, None]).clamp_min(0)
    dy = (vv - (bottom.float() + 0.5)[:, None, None]) * flat[:, None, None]
    return torch.sqrt(dx * dx + dy * dy)


def _ragged(m: Tensor, g: torch.Generator) -> Tensor:
    B, H, W = m.shape
    dev = m.device
    K = _RAGGED_CENTRES
    u0 = torch.rand(B, K, generator=g)
    erode = (torch.rand(B, K, generator=g) < 0.5).to(dev)
    weight = (0.5 + torch.rand(B, K, generator=g)).to(dev)
    inner = F.max_pool2d((~m).float()[:, None], 3, stride=1, padding=1)[:, 0] > 0
    boundary = m & inner  # body pixels next to the background (outside the image counts as body)
    c = _random_pixels(boundary, u0.to(dev)).floor().long()  # [B, K, 2] pixel (column, row)
    # each bite / bump acts within R pixels of its centre: a (2R+1)^2 window per centre, not the whole image
    R = max(2, round(_RAGGED_REACH * max(H, W)))
    off = torch.arange(-R, R + 1, device=dev)
    oy, ox = torch.meshgrid(off, off, indexing="ij")
    ox, oy = ox.reshape(-1), oy.reshape(-1)  # [w]
    keep = ox * ox + oy * oy <= R * R
    ox, oy = ox[keep], oy[keep]
    pu = c[..., 0, None] + ox  # [B, K, w]
    pv = c[..., 1, None] + oy
    inside = (pu >= 0) & (pu < W) & (pv >= 0) & (pv < H)
    d = torch.sqrt((ox * ox + oy * oy).float())[None, None] / weight[..., None]  # [B, K, w]
    d = torch.where(inside, d, torch.full_like(d, float("inf")))
    # erosion centres write into the first H*W slots (they act on body pixels), dilation into the second
    idx = (pv.clamp(0, H - 1) * W + pu.clamp(0, W - 1)) + (~erode).long()[..., None] * (H * W)
    field = torch.full((B, 2 * H * W), float("inf"), device=dev)
    field.scatter_reduce_(1, idx.reshape(B, -1), d.reshape(B, -1), "amin")
    d_in, d_out = field[:, : H * W].view(B, H, W), field[:, H * W:].view(B, H, W)
    return torch.where(m, d_in, d_out)


def _bar(m: Tensor, g: torch.Generator) -> Tensor:
    B, H, W = m.shape
    dev = m.device
    u0 = torch.rand(B, 1, generator=g)
    vertical = (torch.rand(B, generator=g) < 0.5).to(dev)
    tilt = torch.deg2rad(16.0 * torch.rand(B, generator=g) - 8.0).to(dev)
    c = _random_pixels(m, u0.to(dev))[:, 0]  # [B, 2]
    # unit normal of the bar's centre line: (cos, sin) of tilt for a vertical bar, rotated 90° for horizontal
    nx = torch.where(vertical, torch.cos(tilt), -torch.sin(tilt))
    ny = torch.where(vertical, torch.sin(tilt), torch.cos(tilt))
    uu, vv = _grid(H, W, dev)
    return ((uu - c[:, 0, None, None]) * nx[:, None, None] + (vv - c[:, 1, None, None]) * ny[:, None, None]).abs()


_SCORES = {"holes": (_holes, "body"), "shadow": (_shadow, "background"), "ragged": (_ragged, "all"),
           "bar": (_bar, "body")}


def corrupt_silhouettes(masks: Tensor, mode: str, strength: float, *, seed: int) -> Tensor:
    """Corrupt silhouettes like a real segmenter would: holes, an attached shadow, ragged edges or a bar.

    Args:
        masks: clean silhouettes (True = body); row 0 at the top.
        mode: one of :data:`MODES` (``"none"``, ``"holes"``, ``"shadow"``, ``"ragged"``, ``"bar"``).
        strength: changed pixels as a fraction of each mask's body area, in [0, 1].
        seed: seed of the CPU generator that draws the random shapes (same result on every device).

    Returns:
        a new tensor of the input's dtype and device; the input is left unchanged. Empty masks stay empty.

    Shape:
        ``[B, H, W]`` → ``[B, H, W]``.

    Example:
        >>> m = torch.zeros(1, 32, 32, dtype=torch.bool); m[0, 4:28, 12:20] = True
        >>> out = corrupt_silhouettes(m, "holes", 0.25, seed=0)
        >>> int(m.sum()), int((out ^ m).sum()), bool((out & ~m).any())
        (192, 48, False)
    """
    check_shape(masks, "masks", ["B", "H", "W"])
    if masks.dtype not in (torch.bool, torch.uint8):
        raise TypeError(f"'masks' must be a bool or uint8 tensor, got dtype {masks.dtype} instead")
    check_param("mode", mode, choices=MODES)
    strength = float(check_param("strength", strength, kind=(int, float), low=0.0, high=1.0))
    check_param("seed", seed, kind=int)
    m = masks.bool() if masks.dtype != torch.bool else masks
    if mode == "none" or strength == 0.0 or m.shape[0] == 0:
        return masks.clone()
    g = torch.Generator(device="cpu").manual_seed(int(seed))
    out = _corrupt(m, mode, torch.full((m.shape[0],), strength, dtype=torch.float64), g)
    return out if masks.dtype == torch.bool else out.to(masks.dtype)


def _corrupt(m: Tensor, mode: str, strength: Tensor, g: torch.Generator) -> Tensor:
    """:func:`corrupt_silhouettes` of bool masks ``[B, H, W]`` with one strength per mask (``[B]`` float64, CPU),
    drawing from ``g`` (the same draws whatever the strengths)."""
    score_fn, where = _SCORES[mode]
    outs = []
    for s0 in range(0, m.shape[0], _CHUNK):
        mc = m[s0: s0 + _CHUNK]
        score = score_fn(mc, g)  # [b, H, W]
        eligible = {"body": mc, "background": ~mc & mc.flatten(1).any(1)[:, None, None],
                    "all": torch.ones_like(mc) & mc.flatten(1).any(1)[:, None, None]}[where]
        st = strength[s0: s0 + _CHUNK].to(mc.device)
        count = torch.round(st * mc.flatten(1).sum(1).double()).long()
        outs.append(_flip_lowest(mc, eligible, score, count))
    return torch.cat(outs, dim=0)
