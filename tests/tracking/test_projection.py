"""torchsil.tracking.projection: the tracked skeleton in the video's pixels through the reprojection's reframing."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.mocap.pose import PoseCodec
from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera, project
from torchsil.render.silhouettes import render_silhouettes
from torchsil.runtime.framing import Framing
from torchsil.tracking.keypoints import box_heights, keypoint_errors, keypoint_indices
from torchsil.tracking.projection import framed_points, to_frame


@pytest.fixture(scope="module")
def video():
    """A walk filmed by a camera unlike the training one (other image, fill and aim), with its true 2D joints."""
    motion = load_deepmimic("humanoid3d_walk")
    codec = PoseCodec.from_motions([motion])
    x = codec.encode(motion)[::3]
    m = codec.decode(x.double(), camera_azimuth_deg=0.0)
    pts, body = body_points(m), body_model(m.skeleton)
    target = pts[:, 0].clone()
    target[:, 1] += 0.1 * m.skeleton.height()
    cam = Camera(image_size=(240, 320), fill=0.55)
    az = torch.zeros(len(pts), dtype=pts.dtype)
    masks = render_silhouettes(pts, body, az, camera=cam, up="y", height=m.skeleton.height(), target=target).numpy()
    uv, _ = project(pts, target, az, cam, "y", m.skeleton.height())
    truth = uv.numpy()[:, keypoint_indices(m.skeleton)]
    return codec, x, masks, truth


def test_true_poses_land_on_their_joints(video):
    codec, x, masks, truth = video
    framing = Framing(0.8, 0.5, 0.5, 96)
    found = masks.reshape(len(masks), -1).any(axis=1)
    pts = framed_points(codec, x.double(), framing)[:, keypoint_indices(codec.skeleton)]
    got = to_frame(pts, framing.transforms(masks, found))
    err = keypoint_errors(got, truth, box_heights(masks))["plain"]
    assert np.nanmax(err) < 0.02, err  # the truth, rendered twice by two cameras: within 2 % of the body's height


def test_frame_mapping_is_exact_under_a_scaled_copy(video):
    """A video twice the size, shifted: the same joints, doubled and shifted (the similarity is undone exactly)."""
    codec, x, masks, _ = video
    framing = Framing(0.8, 0.5, 0.5, 96)
    big = np.zeros((len(masks), 2 * masks.shape[1] + 10, 2 * masks.shape[2] + 30), bool)
    big[:, 10:, 30:] = masks.repeat(2, axis=1).repeat(2, axis=2)
    found = masks.reshape(len(masks), -1).any(axis=1)
    pts = framed_points(codec, x.double(), framing)
    small = to_frame(pts, framing.transforms(masks, found))
    large = to_frame(pts, framing.transforms(big, found))
    np.testing.assert_allclose(large, 2 * small + np.array([30.0, 10.0]), atol=1e-9)


def test_framed_points_follow_the_rendered_silhouette(video):
    """The framed joints sit inside the reframed render: the hips within the silhouette's box."""
    codec, x, _, _ = video
    framing = Framing(0.8, 0.5, 0.5, 96)
    from torchsil.tracking.quality import render_poses

    r = render_poses(codec, x.double(), Camera(image_size=(96, 96))).numpy()
    norm = framing.normalise(r, r.reshape(len(r), -1).any(axis=1))
    pts = framed_points(codec, x.double(), framing)
    for t in range(0, len(x), 5):
        ys, xs = np.nonzero(norm[t])
        u, v = pts[t, 0]  # the root
        assert xs.min() <= u <= xs.max() + 1 and ys.min() <= v <= ys.max() + 1


def test_errors():
    codec = PoseCodec.from_motions([load_deepmimic("humanoid3d_walk")])
    x = torch.zeros(2, codec.dim, dtype=torch.float64)
    with pytest.raises(TypeError, match="'framing'"):
        framed_points(codec, x, (0.8, 0.5, 0.5))
    with pytest.raises(ValueError, match="'camera'"):
        framed_points(codec, x, Framing(size=64), Camera(image_size=(32, 32)))
    with pytest.raises(ValueError, match="'points'"):
        to_frame(np.zeros((2, 3)), np.zeros((2, 2, 3)))
