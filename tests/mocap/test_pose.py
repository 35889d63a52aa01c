import math

import pytest
import torch

from torchsil.mocap.motion import Motion
from torchsil.mocap.pose import PoseCodec, angle_error, per_angle_error, wrap_degrees
from torchsil.mocap.rotations import euler_to_matrix, rotation_about
from torchsil.mocap.skeleton import Skeleton


def _skeleton(up="y"):
    off = torch.tensor([[0, 1, 0], [0.1, -0.1, 0], [0, -0.4, 0], [0, 0.3, 0], [0.05, 0.1, 0]], dtype=torch.float64)
    if up == "z":
        off = off[:, [0, 2, 1]]
    return Skeleton(("hips", "thigh", "knee", "spine", "LeftFingerBase"), (-1, 0, 1, 0, 3), off,
                    ("ZYX", "ZXY", "Z", "XYZ", "ZXY"), up=up)


def _motion(T=50, seed=0, up="y"):
    g = torch.Generator().manual_seed(seed)
    sk = _skeleton(up)
    e = torch.zeros(T, 5, 3, dtype=torch.float64)
    t = torch.linspace(0, 2 * math.pi, T, dtype=torch.float64)
    e[:, 0, 0] = 30 * torch.sin(t)           # root angles: all three vary
    e[:, 0, 1] = 160 * t / math.pi          # a turn of more than 180 degrees
    e[:, 0, 2] = 5 * torch.cos(t)
    e[:, 1] = 20 * torch.randn(T, 3, generator=g, dtype=torch.float64)
    e[:, 2, 0] = 40 * torch.sin(2 * t)
    e[:, 3, 1] = 0.2  # constant channel: dropped
    e[:, 3, 0] = 10 * torch.sin(t)
    e[:, 4] = 15 * torch.randn(T, 3, generator=g, dtype=torch.float64)  # finger: dropped by name
    return Motion(sk, torch.zeros(T, 3, dtype=torch.float64), e, 1 / 30, name="synthetic")


def test_selection_drops_fingers_and_constant_channels():
    codec = PoseCodec.from_motions([_motion()])
    names = codec.angle_names
    assert names[:3] == ("heading", "tilt_a", "tilt_b")
    assert not any("Finger" in n for n in names)
    assert "spine.Y" not in names and "spine.X" in names
    assert "knee.Z" in names and codec.dim == 4 + 3 + 1 + 1
    custom = PoseCodec.from_motions([_motion()], joints=["knee"])
    assert custom.angle_names[3:] == ("knee.Z",)


@pytest.mark.parametrize("up", ["y", "z"])
def test_encode_decode_round_trip(up):
    m = _motion(up=up)
    codec = PoseCodec.from_motions([m])
    az = torch.linspace(-50, 400, m.num_frames, dtype=torch.float64)
    x = codec.encode(m, az)
    back = codec.decode(x, camera_azimuth_deg=az)
    R0 = euler_to_matrix(m.euler_deg[:, 0], "ZYX")
    R1 = euler_to_matrix(back.euler_deg[:, 0], "ZYX")
    assert torch.allclose(R0, R1, atol=1e-9)
    for j, c in codec.channels:
        assert torch.allclose(back.euler_deg[:, j, c], m.euler_deg[:, j, c], atol=1e-9)
    assert torch.allclose(codec.encode(back, az), x, atol=1e-7)


def test_heading_is_camera_relative_and_continuous():
    m = _motion()
    codec = PoseCodec.from_motions([m])
    x0 = codec.encode(m, 0.0)
    # turn the whole body by alpha about the vertical, and the camera with it: same relative pose
    alpha = 70.0
    R = rotation_about("y", torch.tensor(alpha, dtype=torch.float64)) @ euler_to_matrix(m.euler_deg[:, 0], "ZYX")
    from torchsil.mocap.rotations import matrix_to_euler_continuous
    e = m.euler_deg.clone()
    e[:, 0] = matrix_to_euler_continuous(R, "ZYX")
    turned = Motion(m.skeleton, m.root_positions, e, m.frame_time)
    assert torch.allclose(codec.encode(turned, alpha), x0, atol=1e-7)
    # the (cos, sin) pair has the heading scale and the heading angle is unwrapped (no jumps over 30 deg/frame)
    assert torch.allclose(x0[:, :2].norm(dim=1), torch.full((m.num_frames,), 180 / math.pi, dtype=torch.float64))
    h = codec.angles(x0)[:, 0]
    assert (wrap_degrees(h[1:] - h[:-1]).abs() < 30).all()


def _reference_error(a, b):
    """Paper eq. 5 by loops: wrapped difference, RMS over time per angle, mean over angles."""
    T, n = a.shape
    per = []
    for k in range(n):
        s = 0.0
        for t in range(T):
            d = (float(a[t, k]) - float(b[t, k]) + 180.0) % 360.0 - 180.0
            s += d * d
        per.append(math.sqrt(s / T))
    return per


def test_angle_error_matches_loop_reference():
    g = torch.Generator().manual_seed(1)
    th_a, th_b = torch.rand(40, generator=g) * 360, torch.rand(40, generator=g) * 360
    xa = torch.cat([torch.stack([57.3 * torch.cos(torch.deg2rad(th_a)), 57.3 * torch.sin(torch.deg2rad(th_a))], 1),
                    torch.rand(40, 5, generator=g) * 400 - 200], 1).double()
    xb = torch.cat([torch.stack([3 * torch.cos(torch.deg2rad(th_b)), 3 * torch.sin(torch.deg2rad(th_b))], 1),
                    torch.rand(40, 5, generator=g) * 400 - 200], 1).double()
    ref = _reference_error(torch.cat([th_a[:, None].double(), xa[:, 2:]], 1), torch.cat([th_b[:, None].double(), xb[:, 2:]], 1))
    per = per_angle_error(xa, xb)
    assert torch.allclose(per, torch.tensor(ref, dtype=torch.float64), atol=1e-4)
    assert angle_error(xa, xb) == pytest.approx(sum(ref) / len(ref), abs=1e-4)
    mask = torch.tensor([True, False, True, False, False, False])
    assert angle_error(xa, xb, mask=mask) == pytest.approx((ref[0] + ref[2]) / 2, abs=1e-4)


def test_angle_error_wraps():
    a = torch.tensor([[1.0, 0.0, 179.0]])
    b = torch.tensor([[1.0, 0.0, -179.0]])
    assert angle_error(a, b) == pytest.approx(1.0)  # mean of heading 0 and 2 degrees


def test_exceptions():
    m = _motion()
    codec = PoseCodec.from_motions([m])
    with pytest.raises(ValueError, match="'x'"):
        codec.decode(torch.zeros(3, codec.dim + 1))
    with pytest.raises(ValueError, match="'joints'"):
        PoseCodec.from_motions([m], joints=["nope"])
    with pytest.raises(ValueError, match="'motions'"):
        PoseCodec.from_motions([])
    with pytest.raises(ValueError, match="x_true"):
        angle_error(torch.zeros(3, 4), torch.zeros(4, 4))
    with pytest.raises(ValueError, match="camera_azimuth_deg"):
        codec.encode(m, torch.zeros(3))


def test_codec_round_trips_through_plain_data():
    from torchsil.mocap.deepmimic import load_deepmimic
    m = load_deepmimic("humanoid3d_walk")
    codec = PoseCodec.from_motions([m])
    again = PoseCodec.from_dict(codec.to_dict())
    assert again.skeleton == codec.skeleton and again.channels == codec.channels
    assert torch.equal(again.encode(m, 30.0), codec.encode(m, 30.0))


def test_align_to_skeleton_reorders_joints_by_name(shared_data):
    """GAMES-105 files list one hierarchy in different joint orders: aligned, they share a codec and their
    joint positions are unchanged."""
    from torchsil.mocap.bvh import load_bvh
    from torchsil.mocap.sources import align_to_skeleton
    walk = load_bvh(shared_data / "mocap" / "games105_walk_forward.bvh")
    run = load_bvh(shared_data / "mocap" / "games105_run_forward.bvh")
    assert walk.skeleton.joint_names != run.skeleton.joint_names
    aligned = align_to_skeleton(run, walk.skeleton)
    assert aligned.skeleton.joint_names == walk.skeleton.joint_names
    pos, pos_a = run.joint_positions(), aligned.joint_positions()
    for j, name in enumerate(aligned.skeleton.joint_names):
        assert torch.allclose(pos_a[:, j], pos[:, run.skeleton.joint_names.index(name)], atol=1e-9), name
    codec = PoseCodec.from_motions([walk, aligned])
    assert codec.encode(aligned).shape == (aligned.num_frames, codec.dim)
    cmu = load_bvh(shared_data / "mocap" / "cmu_131_03_start_hop_stop.bvh")
    with pytest.raises(ValueError, match="share one skeleton"):
        align_to_skeleton(cmu, walk.skeleton)


def _decode_reference(codec, x, az):
    """The torch decoding PoseCodec.decode did before it became a shell over runtime.pose.PoseDecoder: the root
    rebuilt with torchsil.mocap.rotations (R_up(θ + az) · tilt), decoded by its continuous Euler solution."""
    from torchsil.mocap.rotations import axis_angle_to_matrix, matrix_to_euler_continuous

    T = x.shape[0]
    euler = codec.defaults.expand(T, -1, -1).clone()
    for k, (j, c) in enumerate(codec.channels):
        euler[:, j, c] = x[:, 4 + k]
    theta = torch.rad2deg(torch.atan2(x[:, 1], x[:, 0])) + az
    a, b = {"y": (2, 0), "z": (0, 1)}[codec.skeleton.up]
    tilt = torch.zeros(T, 3, dtype=torch.float64)
    tilt[:, a], tilt[:, b] = x[:, 2], x[:, 3]
    R = rotation_about(codec.skeleton.up, theta) @ axis_angle_to_matrix(torch.deg2rad(tilt))
    order = codec.skeleton.rotation_orders[0]
    euler[:, 0, : len(order)] = matrix_to_euler_continuous(R, order)
    return euler


@pytest.mark.parametrize("up", ["y", "z"])
def test_decode_and_angles_match_the_torch_reference(up):
    """Regression guard: the numpy decoder behind PoseCodec.decode/angles gives the old torch outputs (float64)."""
    m = _motion(up=up)
    codec = PoseCodec.from_motions([m])
    az = torch.linspace(-50, 700, m.num_frames, dtype=torch.float64)  # the heading crosses ±180° several times
    x = codec.encode(m, az)
    x = x + 0.5 * torch.randn(x.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    for azimuth in (az, 0.0, az.numpy()):
        ref = _decode_reference(codec, x, torch.as_tensor(azimuth, dtype=torch.float64))
        out = codec.decode(x, camera_azimuth_deg=azimuth)
        assert out.euler_deg.dtype == torch.float64 and (out.euler_deg - ref).abs().max() < 1e-9
    heading = torch.rad2deg(torch.atan2(x[:, 1], x[:, 0]))
    a = codec.angles(x)
    assert a.dtype == x.dtype and (a[:, 0] - heading).abs().max() < 1e-12 and torch.equal(a[:, 1:], x[:, 2:])
    assert codec.angles(x.float()).dtype == torch.float32
    assert torch.allclose(codec.angles(x[None]), a[None])  # leading dimensions kept
    with pytest.raises(ValueError, match="'camera_azimuth_deg' must have shape"):
        codec.decode(x, camera_azimuth_deg=az[:-1])
