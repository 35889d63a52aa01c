"""The silhouette's front/back mirror (torchsil.mocap.mirror), checked with the renderer: the depth reflection
(θ → −θ, or 180° − θ for a skeleton seen from the front at θ = 0, with the left/right limbs exchanged) casts
nearly the same silhouette at every heading, the other candidate maps do not; on DeepMimic's skeleton, on the same
walk re-expressed on a turned skeleton and on a Z-up one, and on the BVH captures of ../shared/data."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dataclasses import replace
from pathlib import Path

from torchsil.mocap.bvh import load_bvh, save_bvh
from torchsil.mocap.mirror import lateral_axis, mirror_map
from torchsil.mocap.motion import Motion
from torchsil.mocap.pose import PoseCodec
from torchsil.mocap.rotations import euler_to_matrix, matrix_to_euler_continuous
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


def reframed(m: Motion, R: torch.Tensor, up: str) -> Motion:
    """The same physical motion on a skeleton whose rest frame is turned by R (offsets R·o, local rotations
    R L Rᵀ, every joint with three ZYX channels): p' = R p for every body point; ``up`` names R·(old up)."""
    sk = m.skeleton
    e = torch.zeros_like(m.euler_deg)
    for j, order in enumerate(sk.rotation_orders):
        L = euler_to_matrix(m.euler_deg[:, j, :len(order)], order) if order else \
            torch.eye(3, dtype=R.dtype).expand(m.num_frames, 3, 3)
        e[:, j] = matrix_to_euler_continuous(R @ L @ R.T, "ZYX")
    turned = replace(sk, offsets=sk.offsets @ R.T, end_sites={k: R @ v for k, v in sk.end_sites.items()},
                     rotation_orders=("ZYX",) * sk.num_joints, up=up)
    return Motion(turned, m.root_positions @ R.T, e, m.frame_time, name=f"{m.name}~reframed")


def _mirror_ious(m: Motion, headings=(20.0, 60.0, 110.0, 160.0, 250.0)) -> list[tuple[float, float]]:
    """Per heading: (IoU of the map's mirror, best IoU of the other heading flips with the same limb swap)."""
    codec = PoseCodec.from_motions([m])
    body = body_model(m.skeleton)
    perm, sign = mirror_map(codec)
    frames = codec.encode(m)[::10][:6]
    r = codec.heading_scale
    out = []
    for heading in headings:
        x = frames.clone()
        x[:, 0], x[:, 1] = r * math.cos(math.radians(heading)), r * math.sin(math.radians(heading))
        base = _render(codec, body, x)
        xm = torch.from_numpy(apply_mirror(x.numpy(), perm, sign))
        others = []
        for c, s in ((-1, -1), (-1, 1), (1, -1)):  # the three other flips of the pair, limbs still swapped
            y = xm.clone()
            y[:, 0] *= c
            y[:, 1] *= s
            others.append(_iou(base, _render(codec, body, y)))
        out.append((_iou(base, _render(codec, body, xm)), max(others)))
    return out


_TURN_Y = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=torch.float64)  # 90° about y
_Y_TO_Z = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=torch.float64)  # 90° about x
_TURN_Z = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)  # 90° about z


@pytest.mark.parametrize("frame, up, lateral, flip", [
    (_TURN_Y, "y", 0, "180-theta"),  # hips along x, y-up (b = x): seen from the front at θ = 0, like the BVH captures
    (_Y_TO_Z, "z", 1, "180-theta"),  # hips along y, z-up (b = y)
    (_TURN_Z @ _Y_TO_Z, "z", 0, "-theta"),  # hips along x, z-up (a = x): side-on at θ = 0
])
def test_mirror_on_reframed_skeletons(frame, up, lateral, flip):
    """The heading flip follows the lateral axis: −θ when it is the camera's viewing axis a at θ = 0, 180° − θ
    when it is b; with the other flip the 'mirror' is as unlike the silhouette as an unrelated frame."""
    m = reframed(load_motion("walker/turn_left1", fps=30.0), frame, up)
    codec = PoseCodec.from_motions([m])
    assert m.skeleton.up == up and lateral_axis(codec) == lateral
    perm, sign = mirror_map(codec)
    assert (sign[0], sign[1]) == ((-1.0, 1.0) if flip == "180-theta" else (1.0, -1.0))
    for heading_iou, other_iou in _mirror_ious(m):
        assert heading_iou > 0.8 and heading_iou > other_iou + 0.1, (heading_iou, other_iou)


def test_reframed_zup_bvh_renders_like_the_original(tmp_path):
    """A genuine Z-up BVH of the walk (written and read back, its up axis guessed) casts the original's
    silhouettes, not mirrored, from the camera azimuth 270° further on (az = 0 is +z in a y-up world, +x in a z-up
    one; R maps +z to −y, at az 270°)."""
    m = load_motion("walker/turn_left1", fps=30.0)
    path = save_bvh(reframed(m, _Y_TO_Z, "z"), tmp_path / "zup.bvh")
    z = load_bvh(path)
    assert z.skeleton.up == "z"
    P, Pz = body_points(m)[::20], body_points(z)[::20]  # the same points (the file lists joints depth first)
    names, names_z = list(m.skeleton.joint_names), list(z.skeleton.joint_names)
    order = [names_z.index(n) for n in names]
    torch.testing.assert_close(z.joint_positions()[::20][:, order], m.joint_positions()[::20] @ _Y_TO_Z.T,
                               atol=1e-4, rtol=0)  # BVH's %.6f
    az = torch.arange(len(P), dtype=torch.float64) * 35.0
    kw = dict(camera=Camera(image_size=(96, 96)), height=m.skeleton.height())
    a = render_silhouettes(P, body_model(m.skeleton), az, up="y", **kw)
    b = render_silhouettes(Pz, body_model(z.skeleton), az + 270.0, up="z", **kw)
    assert _iou(a, b) > 0.99 and _iou(a, b.flip(-1)) < 0.95
    assert lateral_axis(PoseCodec.from_motions([z])) == 1  # hips along y = b: its mirror is θ → 180° − θ


BVH = Path(__file__).resolve().parents[3] / "shared" / "data" / "mocap"


@pytest.mark.parametrize("name", ["cmu_walk_trial_unidentified", "games105_walk_forward", "sfu_0005_Walking001"])
def test_mirror_on_shared_captures(name):
    """The real BVH skeletons (hips along x, y-up): the map takes θ → 180° − θ and keeps the silhouette."""
    path = BVH / f"{name}.bvh"
    if not path.is_file():
        pytest.skip(f"{path} is absent (../shared/data is not part of the package)")
    m = load_bvh(path)
    assert lateral_axis(PoseCodec.from_motions([m])) == 0
    for heading_iou, other_iou in _mirror_ious(m):
        assert heading_iou > 0.8 and heading_iou > other_iou + 0.1, (name, heading_iou, other_iou)
