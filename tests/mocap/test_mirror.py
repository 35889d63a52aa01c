"""The silhouette's front/back mirror (torchsil.mocap.mirror), checked with the renderer: the depth reflection
(θ → −θ with the left/right limbs exchanged) casts nearly the same silhouette at every heading, the other
candidate maps do not."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchsil.mocap.mirror import lateral_axis, mirror_map
from torchsil.mocap.pose import PoseCodec
from torchsil.mocap.sources import load_motion
from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.render.silhouettes import render_silhouettes, standing_centre
from torchsil.runtime.hypotheses import apply_mirror


@pytest.fixture(scope="module")
def walk():
    m = load_motion("walker/turn_left1", fps=30.0)
    return m, PoseCodec.from_motions([m])


def _render(codec, body, x):
    mm = codec.decode(x)
    pos = body_points(mm)
    return render_silhouettes(pos, body, torch.zeros(len(x), dtype=torch.float64), camera=Camera(image_size=(96, 96)),
                              up=mm.skeleton.up, height=body.stature, target=standing_centre(pos, body, mm.skeleton.up))


def _iou(a, b):
    return float(((a & b).flatten(1).sum(1).double() / (a | b).flatten(1).sum(1).clamp_min(1).double()).mean())


def test_map_layout(walk):
    m, codec = walk
    perm, sign = mirror_map(codec)
    assert lateral_axis(codec) == 2  # DeepMimic: hips offset along z
    assert sorted(perm.tolist()) == list(range(codec.dim))
    x = codec.encode(m).numpy()
    np.testing.assert_array_equal(apply_mirror(apply_mirror(x, perm, sign), perm, sign), x)  # an involution
    names = codec.angle_names
    col = {n: i + 1 for i, n in enumerate(names[1:])}
    assert perm[col["left_knee.Z"]] == col["right_knee.Z"] and sign[col["left_knee.Z"]] == 1.0
    assert perm[col["chest.X"]] == col["chest.X"] and sign[col["chest.X"]] == -1.0


def test_mirror_keeps_the_silhouette(walk):
    m, codec = walk
    body = body_model(m.skeleton)
    perm, sign = mirror_map(codec)
    frames = codec.encode(m)[::10][:6]
    r = codec.heading_scale
    for heading in (20.0, 60.0, 110.0, 160.0, 250.0):
        x = frames.clone()
        x[:, 0], x[:, 1] = r * math.cos(math.radians(heading)), r * math.sin(math.radians(heading))
        base = _render(codec, body, x)
        full = _iou(base, _render(codec, body, torch.from_numpy(apply_mirror(x.numpy(), perm, sign))))
        others = {}
        for name, (c, s) in {"-theta only": (1, -1), "180-theta": (-1, 1), "theta+180": (-1, -1)}.items():
            y = x.clone()
            y[:, 0] *= c
            y[:, 1] *= s
            others[name] = _iou(base, _render(codec, body, y))
        assert full > 0.8, (heading, full)
        assert full > max(others.values()) + 0.1, (heading, full, others)


def test_codec_keeps_both_sides_so_the_mirror_exists():
    """A training set that moves one arm only (a wave) selects that arm's channels; the codec keeps their left/right
    counterparts too (symmetric=True), so mirror_map is defined; without them it refuses by name."""
    m = load_motion("walker/0walk_forward", fps=30.0)
    names = m.skeleton.joint_names
    li, ri = names.index("left_shoulder"), names.index("right_shoulder")
    e = m.euler_deg.clone()
    e[:, li] = e[0, li]  # the left arm held still: its channels vary by less than min_range_deg
    e[:, ri, 0] = e[:, ri, 0] + 30.0 * torch.linspace(0, 1, m.num_frames, dtype=e.dtype)
    one_sided = type(m)(m.skeleton, m.root_positions, e, m.frame_time, name="wave", loop=False)
    lopsided = PoseCodec.from_motions([one_sided], symmetric=False)
    assert not any(j == li for j, _ in lopsided.channels) and any(j == ri for j, _ in lopsided.channels)
    with pytest.raises(ValueError, match="no mirror channel"):
        mirror_map(lopsided)
    codec = PoseCodec.from_motions([one_sided])
    assert {c for j, c in codec.channels if j == li} == {c for j, c in codec.channels if j == ri}
    perm, sign = mirror_map(codec)
    x = codec.encode(one_sided).numpy()
    np.testing.assert_array_equal(apply_mirror(apply_mirror(x, perm, sign), perm, sign), x)
