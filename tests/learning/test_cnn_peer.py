"""The cnn peer (torchsil.learning.cnn_peer): the flip map against the renderer, a small fit that learns, errors."""
from __future__ import annotations

import pytest
import torch

from torchsil.learning.cnn_peer import SilhouetteCNNPeer, fit_cnn_peer, flip_map, silhouette_net
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.mocap.pose import PoseCodec, angle_error
from torchsil.tracking.quality import mask_iou, render_poses


@pytest.fixture(scope="module")
def walk():
    m = load_deepmimic("walker/turn_left1")
    codec = PoseCodec.from_motions([m])
    xs = [codec.encode(m, camera_azimuth_deg=az).float() for az in (0.0, 90.0, 180.0, 270.0)]
    x = torch.cat(xs)
    masks = render_poses(codec, x.double(), image_size=(32, 32))
    return codec, x, masks


def test_flip_map_is_the_image_flip(walk):
    """The pose the flip map gives renders exactly as the silhouette flipped left-right, at every heading."""
    codec, x, masks = walk
    perm, sign = flip_map(codec)
    xf = x.double()[::7, perm] * sign
    flipped = render_poses(codec, xf, image_size=(32, 32))
    assert mask_iou(masks[::7].flip(-1), flipped).min() > 0.999
    assert mask_iou(masks[::7], flipped).mean() < 0.8  # not the identity: the silhouettes do change


def test_small_fit_learns(walk):
    codec, x, masks = walk
    val = torch.zeros(len(x), dtype=torch.bool)
    val[::5] = True
    peer, info = fit_cnn_peer(masks[~val], x[~val], masks[val], x[val], size=32, epochs=8,
                              batch_size=16, mirror=flip_map(codec), seed=0)
    mean = x[~val].mean(0, keepdim=True).expand(int(val.sum()), -1)
    assert info["val_error_deg"] < 0.9 * angle_error(mean, x[val]), info  # 0.82x here after 8 short epochs
    assert 1 <= info["epochs"] <= 8 and info["best_epoch"] <= info["epochs"]
    got = peer.predict(masks[val])
    assert got.shape == x[val].shape and angle_error(got, x[val]) == pytest.approx(info["val_error_deg"], rel=1e-5)
    assert all(not p.requires_grad for p in peer.parameters())


def test_seeded(walk):
    codec, x, masks = walk
    a, b = (fit_cnn_peer(masks[:96], x[:96], masks[96:128], x[96:128], size=32, epochs=1, batch_size=16,
                         mirror=flip_map(codec), seed=3)[0] for _ in range(2))
    assert torch.equal(a.predict(masks[:8]), b.predict(masks[:8]))


def test_errors(walk):
    codec, x, masks = walk
    with pytest.raises(ValueError, match="'size'"):
        fit_cnn_peer(masks, x, masks, x, size=24)
    with pytest.raises(ValueError, match="'size'"):
        fit_cnn_peer(masks, x, masks, x, size=64)  # larger than the masks
    with pytest.raises(ValueError, match="'x_train'"):
        fit_cnn_peer(masks, x[:-1], masks, x)
    peer = SilhouetteCNNPeer(silhouette_net(32, x.shape[1]), 32, 32, x.mean(0), x.std(0))
    with pytest.raises(ValueError, match="'masks'"):
        peer.predict(masks[:, :16, :16])
