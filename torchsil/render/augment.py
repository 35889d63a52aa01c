"""Silhouette-domain augmentation: make clean renders look like what real segmenters deliver.

Real masks (chroma key, background subtraction, a learned segmenter) differ from capsule renders in ways
that are local to the outline: soft and ragged edges, a body eroded or dilated by a few pixels, small holes,
feet cut off or a shadow merged at the feet. :func:`augment_silhouettes` applies a random subset of these to
each mask of a batch, in this order (the order a camera and a segmenter produce them in):

1. ``shadow``: :func:`torchsil.render.corrupt.corrupt_silhouettes` ``"shadow"`` (a flat blob at the feet).
2. ``feet``: the lowest ``f`` of the body's height removed (``f`` up to ``feet_fraction``): missing feet.
3. ``blur``: the mask blurred with a Gaussian (σ up to ``blur_sigma`` px), plus smooth noise of amplitude up
   to ``edge_noise`` (a Gaussian field of σ ``noise_sigma`` px, unit std), thresholded at ``0.5 ± threshold``:
   soft, wavy edges and sub-pixel erosion or dilation, as a segmenter's probability map thresholded.
4. ``morph``: erosion or dilation (equally likely) by a disc of radius 1 .. ``morph_radius`` px.
5. ``ragged``: :func:`~torchsil.render.corrupt.corrupt_silhouettes` ``"ragged"`` (bites and bumps).
6. ``holes``: :func:`~torchsil.render.corrupt.corrupt_silhouettes` ``"holes"``.

Each step happens to a mask with its probability ``p_*``; strengths are drawn uniformly per mask. All draws
come from one CPU ``torch.Generator`` seeded with ``seed``, in a fixed order, so the result is reproducible
and the same on every device; the input is never modified.

kornia: the blur is ``kornia.filters.gaussian_blur2d`` (one σ per mask, reflect-101 borders; the tests compare
it with ``cv2.GaussianBlur``) and the morphology ``kornia.morphology.dilation`` / ``erosion`` with a disc
structuring element (geodesic borders; compared with ``cv2.dilate`` / ``cv2.erode``). Where kornia did not
fit: its morphology takes one kernel per call, so masks are grouped by radius; with a fixed σ its
``gaussian_blur2d`` was 5x slower than with a per-mask σ tensor (torch 2.13 CPU, kornia 0.9.2), so the smooth
edge noise is upsampled from a coarse grid instead of blurred; the feet cut and the corrupt modes are plain
torch (no kornia op does them).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F
from torch import Tensor

from torchsil._checks import check_param, check_shape
from torchsil.render.corrupt import _corrupt

__all__ = ["AugmentPolicy", "augment_silhouettes", "disc_kernel", "NO_AUGMENT", "REAL_MASKS"]


@dataclass(frozen=True)
class AugmentPolicy:
    """Probabilities (``p_*``, each in [0, 1]) and maximum strengths of the augmentation steps.

    The default does nothing (all probabilities 0); :data:`REAL_MASKS` is a policy tuned on what the chroma-key
    and learned-segmenter masks in ``studies/appearance_tradeoff/domain_gap.py`` look like.
    """

    p_shadow: float = 0.0
    shadow_strength: float = 0.15   # added area / body area, at most
    p_feet: float = 0.0
    feet_fraction: float = 0.06     # removed height / body height, at most
    p_blur: float = 0.0
    blur_sigma: float = 2.0         # px, at most (at least 0.5)
    edge_noise: float = 0.3         # amplitude of the noise added before thresholding, at most
    noise_sigma: float = 2.0        # px, smoothness of that noise
    threshold: float = 0.15         # the threshold is 0.5 ± up to this
    p_morph: float = 0.0
    morph_radius: int = 2           # px, at most
    p_ragged: float = 0.0
    ragged_strength: float = 0.05
    p_holes: float = 0.0
    holes_strength: float = 0.03

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.startswith("p_"):
                check_param(f.name, v, kind=(int, float), low=0.0, high=1.0)
            elif f.name == "morph_radius":
                check_param(f.name, v, kind=int, low=1, high=16)
            elif f.name == "blur_sigma":
                check_param(f.name, v, kind=(int, float), low=0.5, high=16.0)
            elif f.name == "noise_sigma":
                check_param(f.name, v, kind=(int, float), low=0.5, high=16.0)
            elif f.name == "threshold":
                check_param(f.name, v, kind=(int, float), low=0.0, high=0.45)
            elif f.name == "edge_noise":
                check_param(f.name, v, kind=(int, float), low=0.0, high=2.0)
            else:
                check_param(f.name, v, kind=(int, float), low=0.0, high=1.0)

    def is_off(self) -> bool:
        return all(getattr(self, f.name) == 0 for f in fields(self) if f.name.startswith("p_"))


NO_AUGMENT = AugmentPolicy()
#: what real segmenter masks suffer, roughly: most have soft edges, many a pixel of erosion or dilation, some a
#: shadow, cut feet, ragged edges or a small hole. Gentle enough that 4-6 px limbs at 128 x 128 survive.
REAL_MASKS = AugmentPolicy(p_shadow=0.2, shadow_strength=0.1, p_feet=0.15, feet_fraction=0.05, p_blur=0.8,
                           blur_sigma=1.5, edge_noise=0.15, noise_sigma=2.0, threshold=0.1, p_morph=0.4,
                           morph_radius=1, p_ragged=0.3, ragged_strength=0.03, p_holes=0.1, holes_strength=0.02)


def disc_kernel(radius: int, *, device: torch.device | str | None = None) -> Tensor:
    """Disc structuring element: ones where ``dx² + dy² <= radius²``.

    Shape:
        ``[2·radius + 1, 2·radius + 1]`` float32.
    """
    check_param("radius", radius, kind=int, low=0)
    o = torch.arange(-radius, radius + 1, device=device)
    return ((o[:, None] ** 2 + o[None, :] ** 2) <= radius * radius).float()


def _blur_threshold(m: Tensor, sigma: Tensor, noise_amp: Tensor, thr: Tensor, noise_sigma: float,
                    g: torch.Generator) -> Tensor:
    from kornia.filters import gaussian_blur2d

    b, H, W = m.shape
    dev = m.device
    x = m.float()[:, None]  # [b, 1, H, W]
    k = 2 * math.ceil(3.0 * float(sigma.max())) + 1
    s2 = sigma.float().to(dev)[:, None].expand(b, 2).contiguous()
    x = gaussian_blur2d(x, (k, k), s2)
    # smooth noise: white noise on a grid of spacing 2·noise_sigma, upsampled bicubically (5x cheaper than
    # blurring full-size noise with kornia's fixed-σ path, which is slower than its per-mask-σ one here)
    step = 2.0 * noise_sigma
    gh, gw = max(2, math.ceil(H / step) + 1), max(2, math.ceil(W / step) + 1)
    noise = torch.randn(b, 1, gh, gw, generator=g).to(dev)
    noise = F.interpolate(noise, size=(H, W), mode="bicubic", align_corners=False)
    noise = noise / noise.flatten(1).std(1).clamp_min(1e-6)[:, None, None, None]
    x = x + noise_amp.float().to(dev)[:, None, None, None] * noise * 4 * x * (1 - x)  # at the edges only
    return (x[:, 0] >= thr.float().to(dev)[:, None, None]) & (x[:, 0] > 0)


def _morph(m: Tensor, radius: Tensor, dilate: Tensor) -> Tensor:
    from kornia.morphology import dilation, erosion

    out = m.clone()
    for r in torch.unique(radius).tolist():
        kern = disc_kernel(int(r), device=m.device)
        for d in (True, False):
            sel = ((radius == r) & (dilate == d)).to(m.device)
            if not bool(sel.any()):
                continue
            x = m[sel].float()[:, None]
            y = dilation(x, kern) if d else erosion(x, kern)
            out[sel] = y[:, 0] > 0.5
    return out


def _cut_feet(m: Tensor, frac: Tensor) -> Tensor:
    B, H, W = m.shape
    rows = torch.arange(H, device=m.device)
    any_row = m.any(-1)  # [B, H]
    bottom = torch.where(any_row, rows, torch.full_like(rows, -1)).amax(1)
    top = torch.where(any_row, rows, torch.full_like(rows, H)).amin(1)
    cut = bottom.double() + 1 - frac.to(m.device) * (bottom - top + 1).double()  # rows >= cut are removed
    return m & (rows[None, :, None].double() < cut[:, None, None])


def augment_silhouettes(masks: Tensor, policy: AugmentPolicy, seed: int) -> Tensor:
    """Seeded, batched augmentation of silhouettes towards real segmenter masks (steps in the module docstring).

    Args:
        masks: silhouettes (True = body), bool or uint8; row 0 at the top.
        policy: probabilities and strengths (:class:`AugmentPolicy`); an all-off policy returns a copy.
        seed: seed of the CPU generator behind every draw.

    Returns:
        a new tensor of the input's dtype and device.

    Shape:
        ``[B, H, W]`` → ``[B, H, W]``.

    Example:
        >>> m = torch.zeros(2, 32, 32, dtype=torch.bool); m[:, 4:28, 12:20] = True
        >>> out = augment_silhouettes(m, AugmentPolicy(p_morph=1.0, morph_radius=1), seed=0)
        >>> [int(o.sum()) in (22 * 6, 26 * 10 - 4) for o in out]  # each eroded or dilated by a radius-1 disc
        [True, True]
    """
    check_shape(masks, "masks", ["B", "H", "W"])
    if masks.dtype not in (torch.bool, torch.uint8):
        raise TypeError(f"'masks' must be a bool or uint8 tensor, got dtype {masks.dtype} instead")
    if not isinstance(policy, AugmentPolicy):
        raise TypeError(f"'policy' must be an AugmentPolicy, got {type(policy).__name__} instead")
    check_param("seed", seed, kind=int)
    m = masks.bool()
    B = m.shape[0]
    if B == 0 or policy.is_off():
        return masks.clone()
    g = torch.Generator(device="cpu").manual_seed(int(seed))
    u = torch.rand(B, 12, generator=g, dtype=torch.float64)  # every per-mask draw, fixed columns
    P = policy
    m = m.clone()

    def chosen(col: int, p: float) -> Tensor:
        return u[:, col] < p

    sel = chosen(0, P.p_shadow)
    if bool(sel.any()):
        m[sel.to(m.device)] = _corrupt(m[sel.to(m.device)], "shadow", u[sel, 1] * P.shadow_strength, g)
    sel = chosen(2, P.p_feet)
    if bool(sel.any()):
        d = sel.to(m.device)
        m[d] = _cut_feet(m[d], u[sel, 3] * P.feet_fraction)
    sel = chosen(4, P.p_blur)
    if bool(sel.any()):
        d = sel.to(m.device)
        sigma = 0.5 + u[sel, 5] * (P.blur_sigma - 0.5)
        thr = 0.5 + (2 * u[sel, 6] - 1) * P.threshold
        m[d] = _blur_threshold(m[d], sigma, u[sel, 7] * P.edge_noise, thr, P.noise_sigma, g)
    sel = chosen(8, P.p_morph)
    if bool(sel.any()):
        d = sel.to(m.device)
        radius = 1 + (u[sel, 9] * P.morph_radius).floor().long().clamp_max(P.morph_radius - 1)
        m[d] = _morph(m[d], radius, u[sel, 10] < 0.5)
    for col, mode, p, strength in ((11, "ragged", P.p_ragged, P.ragged_strength),
                                   (None, "holes", P.p_holes, P.holes_strength)):
        draw = torch.rand(B, 2, generator=g, dtype=torch.float64)
        sel = draw[:, 0] < p
        if bool(sel.any()):
            d = sel.to(m.device)
            m[d] = _corrupt(m[d], mode, draw[sel, 1] * strength, g)
    return m if masks.dtype == torch.bool else m.to(masks.dtype)
