"""SequenceSpec appearance settings: plain specs unchanged (masks and cache key), settings in the hash, sampling."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.mocap.pose import PoseCodec
from torchsil.render import dataset as D
from torchsil.render.augment import REAL_MASKS, AugmentPolicy
from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.render.silhouettes import render_silhouettes, standing_centre
from torchsil.render.variation import BodyShape, Outfit

CAM = Camera(image_size=(64, 64))


@pytest.fixture(scope="module")
def walk():
    m = load_deepmimic("humanoid3d_walk")
    return m, PoseCodec.from_motions([m])


def old_hash(specs, codec, camera, n_points, build):
    """The cache key as it was computed before SequenceSpec had appearance fields."""
    h = hashlib.sha256()
    h.update(json.dumps({"version": D.DATASET_VERSION, "camera": repr(camera), "n_points": n_points, "build": build,
                         "channels": codec.channels, "up": codec.skeleton.up}).encode())
    for spec in specs:
        m = spec.motion
        h.update(m.name.encode())
        h.update(np.ascontiguousarray(m.euler_deg.cpu().numpy()).tobytes())
        h.update(np.ascontiguousarray(m.root_positions.cpu().numpy()).tobytes())
        h.update(np.ascontiguousarray(m.skeleton.offsets.cpu().numpy()).tobytes())
        h.update(np.ascontiguousarray(spec.azimuths().numpy()).tobytes())
    return h.hexdigest()[:20]


def build(specs, codec):
    return D.build_silhouette_set(specs, codec, camera=CAM, n_points=64, use_cache=False, progress=False)


class TestAppearance:
    def test_plain_is_unchanged(self, walk):
        m, codec = walk
        specs = [D.SequenceSpec(m, 0.0), D.SequenceSpec(m, 90.0, augment=AugmentPolicy())]
        s = build(specs, codec)
        body = body_model(m.skeleton)
        pts = body_points(m)
        for i, az in enumerate((0.0, 90.0)):  # the masks of the renderer called as before
            ref = render_silhouettes(pts, body, torch.full((m.num_frames,), az, dtype=torch.float64), camera=CAM,
                                     up=m.skeleton.up, height=body.stature,
                                     target=standing_centre(pts, body, m.skeleton.up))
            assert torch.equal(s.masks[s.sequence == i], ref)
        assert D._config_hash(specs, codec, CAM, 64, 1.0) == old_hash(specs, codec, CAM, 64, 1.0)

    def test_settings_enter_the_hash(self, walk):
        m, codec = walk
        keys = {D._config_hash([spec], codec, CAM, 64, 1.0) for spec in (
            D.SequenceSpec(m, 0.0), D.SequenceSpec(m, 0.0, body_shape=BodyShape(girth=1.2)),
            D.SequenceSpec(m, 0.0, outfit=Outfit(hair="bun")), D.SequenceSpec(m, 0.0, augment=REAL_MASKS),
            D.SequenceSpec(m, 0.0, augment=REAL_MASKS, augment_seed=1))}
        assert len(keys) == 5

    def test_varied_sets(self, walk, tmp_path):
        m, codec = walk
        plain = [D.SequenceSpec(m, az) for az in (0.0, 90.0, 180.0)]
        a = D.vary_sequences(plain, 0)
        assert D.vary_sequences(plain, 0) == a and D.vary_sequences(plain, 1) != a
        assert len({s.body_shape for s in a}) == 3 and all(s.augment is None for s in a)
        same = D.vary_sequences(plain, 0, per_motion=True, augment=REAL_MASKS)
        assert len({s.body_shape for s in same}) == 1 and len({s.augment_seed for s in same}) == 3
        s_plain, s_var, s_aug = build(plain, codec), build(a, codec), build(same, codec)
        assert not torch.equal(s_var.masks, s_plain.masks) and not torch.equal(s_aug.masks, s_plain.masks)
        assert torch.equal(s_var.x, s_plain.x)  # poses are the motion's, whatever the body
        # cached under its own key, reloaded equal
        kw = dict(camera=CAM, n_points=64, cache_dir=tmp_path, progress=False)
        first = D.build_silhouette_set(same, codec, **kw)
        again = D.build_silhouette_set(same, codec, **kw)
        assert torch.equal(first.masks, again.masks) and len(list(tmp_path.iterdir())) == 1
        assert torch.equal(first.masks, s_aug.masks)

    def test_exception(self, walk):
        m, _ = walk
        with pytest.raises(TypeError, match="'body_shape'"):
            D.SequenceSpec(m, 0.0, body_shape=1.2)
        with pytest.raises(TypeError, match="'augment'"):
            D.SequenceSpec(m, 0.0, augment="blur")
        with pytest.raises(TypeError, match="'specs\\[0\\]'"):
            D.vary_sequences([m], 0)
        with pytest.raises(TypeError, match="'augment'"):
            D.vary_sequences([D.SequenceSpec(m)], 0, augment=1)
