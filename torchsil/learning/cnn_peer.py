"""A stronger peer: a small convolutional network from the framed silhouette itself to the pose vector.

What a modern engineer would try first on silhouettes (issue 24), held to the same rules as the other peers of
:mod:`torchsil.learning.peers`: per frame, trained on the tracker's own training renders, no tuning on the test.

Recipe (``cnn``). The framed silhouette (``[S, S]`` bool, as the tracker sees it) is area-averaged to
``size × size`` (64: every pixel the mean of a 2 × 2 block of the 128 × 128 image), then four 3 × 3 convolutions of
stride 2 (channels 16, 32, 64, 64; batch norm, ReLU) bring it to 4 × 4 × 64, and two linear layers (256, ReLU) give
x standardised (each coordinate to zero mean, unit variance over the training set, as the MLP peer's). Mean squared
error, AdamW (lr 2e-3, weight decay 1e-4, batch 128), seeded, a one-cycle learning-rate schedule over ``epochs``
epochs (a fixed count, so that a fit does not depend on the machine's load; an optional ``budget_s`` lowers it
after the first epoch to what fits in that many seconds), the eq.-5 validation error measured after every epoch
and the best epoch's weights kept.
Silhouettes are flipped left-right with probability 1/2 in training together with their flipped poses where a
flip map is given (:func:`flip_map`: the image flip is the silhouette's front/back mirror, which keeps the
silhouette, followed by a half turn, which flips it).

:class:`SilhouetteCNNPeer` is an ``nn.Module`` with fixed buffers; :meth:`SilhouetteCNNPeer.predict` maps framed
masks ``[T, S, S]`` to ``x [T, m]`` in batches; device and dtype follow the fitted parameters.
"""
from __future__ import annotations

import copy
import math
import time

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchsil._checks import check_param, check_shape, check_tensor
from torchsil.mocap.pose import angle_error

__all__ = ["SilhouetteCNNPeer", "fit_cnn_peer", "silhouette_net", "flip_map"]


def silhouette_net(size: int, m: int) -> nn.Sequential:
    """The network: four stride-2 3 × 3 convolutions (16, 32, 64, 64) with batch norm and ReLU, then 256 → m."""
    layers: list[nn.Module] = []
    c_in = 1
    for c in (16, 32, 64, 64):
        layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU()]
        c_in = c
    side = size // 16
    layers += [nn.Flatten(), nn.Linear(64 * side * side, 256), nn.ReLU(), nn.Linear(256, m)]
    return nn.Sequential(*layers)


def flip_map(codec) -> tuple[Tensor, Tensor]:
    """``(perm, sign)`` with ``sign · x[perm]`` the pose whose silhouette is x's flipped left-right in the image.

    :func:`torchsil.mocap.mirror.mirror_map` (the depth reflection: the same silhouette) composed with
    θ → θ + 180° (the heading pair negated: the silhouette flipped).
    """
    from torchsil.mocap.mirror import mirror_map

    perm, sign = mirror_map(codec)
    perm, sign = torch.as_tensor(perm, dtype=torch.long), torch.as_tensor(sign, dtype=torch.float64).clone()
    if perm[0] != 0 or perm[1] != 1:
        raise ValueError("the mirror map must keep the heading pair in x[:, :2]")
    sign[:2] = -sign[:2]
    return perm, sign


def _downsample(masks: Tensor, size: int, dtype: torch.dtype) -> Tensor:
    """Bool ``[B, S, S]`` → ``[B, 1, size, size]`` coverage in [0, 1] (area averaging)."""
    x = masks.to(dtype)[:, None]
    return F.adaptive_avg_pool2d(x, size) if x.shape[-1] != size else x


class SilhouetteCNNPeer(nn.Module):
    """x = x_mean + x_std · net(masks downsampled to ``size``), the ``cnn`` peer (module docstring)."""

    name = "cnn"

    def __init__(self, net: nn.Sequential, size: int, image_size: int, x_mean: Tensor, x_std: Tensor):
        super().__init__()
        check_param("size", size, kind=int, low=16)
        check_param("image_size", image_size, kind=int, low=size)
        m = net[-1].out_features
        check_shape(x_mean, "x_mean", [m])
        check_shape(x_std, "x_std", [m])
        self.net = net
        self.size, self.image_size = int(size), int(image_size)
        ref = net[-1].weight
        self.register_buffer("x_mean", x_mean.detach().to(ref).clone())
        self.register_buffer("x_std", x_std.detach().to(ref).clone())

    @property
    def pose_dim(self) -> int:
        return int(self.net[-1].out_features)

    def predict(self, masks: Tensor, batch_size: int = 512) -> Tensor:
        """Framed silhouettes ``[T, S, S]`` (bool or 0/1, S = the training image side) → x ``[T, m]``."""
        check_tensor(masks, "masks")
        check_shape(masks, "masks", ["T", self.image_size, self.image_size])
        check_param("batch_size", batch_size, kind=int, low=1)
        ref = self.x_mean
        self.net.eval()
        out = []
        with torch.no_grad():
            for s in range(0, masks.shape[0], batch_size):
                chunk = masks[s:s + batch_size].to(ref.device) != 0
                out.append(self.x_mean + self.x_std * self.net(_downsample(chunk, self.size, ref.dtype)))
        return torch.cat(out) if out else ref.new_zeros(0, self.pose_dim)

    def forward(self, masks: Tensor) -> Tensor:
        return self.predict(masks)


def fit_cnn_peer(masks_train: Tensor, x_train: Tensor, masks_val: Tensor, x_val: Tensor, *, seed: int = 0,
                 size: int = 64, epochs: int = 10, budget_s: float | None = None, batch_size: int = 128,
                 lr: float = 2e-3, mirror: tuple[Tensor, Tensor] | None = None,
                 dtype: torch.dtype = torch.float32) -> tuple[SilhouetteCNNPeer, dict]:
    """The ``cnn`` peer (recipe in the module docstring), trained on masks_train's device.

    Args:
        masks_train: ``[N, S, S]`` framed training silhouettes; x_train ``[N, m]`` their poses.
        masks_val, x_val: the validation sequence (the best epoch by its eq.-5 error).
        seed: initial weights, batch order and flips.
        size: the network's input side (a multiple of 16).
        epochs: the epochs trained (the schedule's length).
        budget_s: a cap on the wall-clock seconds of training: after the first epoch, the epoch count becomes the
            first epoch's time into it when that is fewer (at least 1); ``None``: ``epochs`` whatever the time.
        mirror: ``(perm, sign)`` of the pose under a left-right image flip (:func:`flip_map`): a flipped silhouette
            is trained with its flipped pose; ``None``: no flips.

    Returns:
        the peer (best validation epoch) and {"epochs", "best_epoch", "val_error_deg", "curve", "seconds"}.
    """
    for name, t in (("masks_train", masks_train), ("masks_val", masks_val)):
        check_tensor(t, name)
    b = check_shape(masks_train, "masks_train", ["N", "S", "S"])
    check_shape(x_train, "x_train", [b["N"], "m"])
    check_shape(masks_val, "masks_val", ["V", b["S"], b["S"]])
    check_shape(x_val, "x_val", [masks_val.shape[0], x_train.shape[1]])
    check_param("size", size, kind=int, low=16)
    if size % 16 or size > b["S"]:
        raise ValueError(f"The 'size' parameter must be a multiple of 16 no larger than the masks' side {b['S']}, "
                         f"got {size} instead")
    if budget_s is not None:
        check_param("budget_s", budget_s, low=0.0, low_open=True)
    check_param("epochs", epochs, kind=int, low=1)
    check_param("batch_size", batch_size, kind=int, low=1)
    check_param("lr", lr, low=0.0, low_open=True)
    check_param("seed", seed, kind=int)
    dev = masks_train.device
    xt = x_train.to(device=dev, dtype=dtype)
    x_mean, x_std = xt.mean(0), xt.std(0).clamp_min(1e-8)
    xn = (xt - x_mean) / x_std
    if mirror is not None:
        perm, sign = (torch.as_tensor(v, device=dev) for v in mirror)
        xn_flip = ((xt[:, perm] * sign.to(dtype)) - x_mean) / x_std
    images = _downsample(masks_train != 0, size, dtype)  # [N, 1, size, size], once
    g = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = silhouette_net(size, xt.shape[1]).to(device=dev, dtype=dtype)
    peer = SilhouetteCNNPeer(net, size, b["S"], x_mean, x_std)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    N, steps_per_epoch = images.shape[0], math.ceil(images.shape[0] / batch_size)
    best_err, best_state, best_epoch, curve = math.inf, copy.deepcopy(net.state_dict()), 0, []
    t0 = time.perf_counter()
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=epochs * steps_per_epoch)
    epoch = 0
    while epoch < epochs:
        epoch += 1
        net.train()
        order = torch.randperm(N, generator=g).to(dev)
        flips = torch.rand(N, generator=g).to(dev) < 0.5 if mirror is not None else None
        for s in range(0, N, batch_size):
            i = order[s:s + batch_size]
            img, target = images[i], xn[i]
            if flips is not None:
                f = flips[i]
                img = torch.where(f[:, None, None, None], img.flip(-1), img)
                target = torch.where(f[:, None], xn_flip[i], target)
            loss = (net(img) - target).pow(2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if sched.last_epoch + 1 < sched.total_steps:
                sched.step()
        if epoch == 1 and budget_s is not None:  # a budget shortens the run (the schedule then ends early)
            per_epoch = time.perf_counter() - t0
            epochs = int(max(1, min(epochs, budget_s // max(per_epoch, 1e-9))))
        err = angle_error(peer.predict(masks_val), x_val.to(peer.x_mean))
        curve.append(round(err, 4))
        if err < best_err:
            best_err, best_state, best_epoch = err, copy.deepcopy(net.state_dict()), epoch
    net.load_state_dict(best_state)
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return peer, {"epochs": len(curve), "best_epoch": best_epoch, "val_error_deg": best_err, "curve": curve,
                  "seconds": round(time.perf_counter() - t0, 1)}
