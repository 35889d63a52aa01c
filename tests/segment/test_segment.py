"""torchsil.runtime.segment: the backends on the green-screen clip (chroma-key truth), on a panning camera, the
crop geometry against a slow reference, argument errors, and a torch-free import."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from segment_helpers import REPO, iou, iou_loop, load_clip, panning_composite
from torchsil.runtime import segment as S

needs_models = pytest.mark.skipif(not S.learned_available(), reason="learned segmenter models not installed")
EVERY = 3  # frames of the clip used by the learned-backend tests (28 of 84: the clip changes slowly)


@pytest.fixture(scope="module")
def clip(shared_data):
    return load_clip(shared_data)


@pytest.fixture(scope="module")
def learned():
    if not S.learned_available():
        pytest.skip("learned segmenter models not installed")
    return S.make_segmenter("learned")


# ---------------------------------------------------------------------------------------------- smoke
@pytest.mark.parametrize("name", ["median", "mog2", pytest.param("learned", marks=needs_models)])
def test_smoke(name):
    seg = S.make_segmenter(name)
    assert isinstance(seg, S.Segmenter) and seg.name == name and name in repr(seg) or "Learned" in repr(seg)
    frames = np.full((3, 72, 128, 3), 120, np.uint8)  # an empty grey scene: nobody there
    masks = S.segment_frames(frames, seg)
    assert masks.shape == (3, 72, 128) and masks.dtype == np.bool_ and not masks.any()
    assert S.segment_frames(frames, name).shape == (3, 72, 128)


def test_default_segmenter():
    assert S.default_segmenter() == ("learned" if S.learned_available() else "median")
    assert S.learned_available(REPO / "nowhere") is False


def test_iou_vs_loop():
    rng = np.random.default_rng(0)
    a, b = rng.random((4, 9, 7)) > 0.5, rng.random((4, 9, 7)) > 0.6
    a[3] = b[3] = False
    np.testing.assert_allclose(iou(a, b), iou_loop(a, b))


# ---------------------------------------------------------------------------------------------- geometry
def test_roi_transform_vs_reference():
    """The crop matrix against its definition: box centre → crop centre, longer side → side / scale (continuous
    coordinates), and the OpenCV warp samples the frame where the matrix says (checked pixel by pixel)."""
    box = np.array([40, 10, 70, 90])  # 30 × 80
    side, scale = 32, 1.25
    M = S.roi_transform(box, scale, side)
    s = side / (scale * 80)
    assert M[0, 0] == pytest.approx(s) and M[1, 1] == pytest.approx(s) and M[0, 1] == M[1, 0] == 0
    centre = M @ np.array([55 - 0.5, 50 - 0.5, 1.0]) + 0.5  # continuous (55, 50) in OpenCV's index coordinates
    np.testing.assert_allclose(centre, [side / 2, side / 2])
    import cv2

    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, (100, 120, 3), dtype=np.uint8)
    crop = cv2.warpAffine(frame, M, (side, side), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    Minv = np.linalg.inv(np.vstack([M, [0, 0, 1]]))[:2]
    ref = np.zeros_like(crop, dtype=np.float64)
    for y in range(side):  # slow reference: bilinear sampling of the frame at the inverse-mapped pixel centre
        for x in range(side):
            u, v = Minv @ np.array([x, y, 1.0])
            x0, y0 = int(np.floor(u)), int(np.floor(v))
            fx, fy = u - x0, v - y0
            acc = np.zeros(3)
            for dy, wy in ((0, 1 - fy), (1, fy)):
                for dx, wx in ((0, 1 - fx), (1, fx)):
                    yy, xx = y0 + dy, x0 + dx
                    if 0 <= yy < 100 and 0 <= xx < 120:
                        acc += wy * wx * frame[yy, xx]
            ref[y, x] = acc
    assert np.abs(crop.astype(np.float64) - ref).max() <= 1.0  # OpenCV's fixed-point interpolation


def test_letterbox():
    frame = np.full((100, 100, 3), 200, np.uint8)  # square into 144 × 256: pillar-boxed
    out, (r0, r1, c0, c1) = S._letterbox(frame, (144, 256))
    assert out.shape == (144, 256, 3) and (r0, r1) == (0, 144) and (c0, c1) == (56, 200)
    assert (out[:, :c0] == 0).all() and (out[:, c1:] == 0).all() and (out[:, c0:c1] == 200).all()


# ---------------------------------------------------------------------------------------------- exceptions
def test_exception():
    with pytest.raises(ValueError, match="'name' parameter must be one of"):
        S.make_segmenter("grabcut")
    seg = S.make_segmenter("median")
    with pytest.raises(ValueError, match="'frames'"):
        S.segment_frames(np.zeros((2, 8, 8), np.uint8), seg)  # no colour axis
    with pytest.raises(TypeError, match="'frames' must have dtype uint8"):
        S.segment_frames(np.zeros((2, 8, 8, 3), np.float32), seg)
    with pytest.raises(TypeError, match="'segmenter' parameter"):
        S.segment_frames(np.zeros((2, 8, 8, 3), np.uint8), 3)
    with pytest.raises(ValueError, match="'method' parameter"):
        S.BackgroundSegmenter("learned")
    with pytest.raises(S.SegmenterError, match="selfie_landscape.onnx' is missing"):
        S.LearnedSegmenter(models_dir=REPO / "nowhere")
    with pytest.raises(ValueError, match="'threshold' parameter"):
        S.LearnedSegmenter(threshold=1.0)
    with pytest.raises(ValueError, match="'threads' parameter"):
        S.LearnedSegmenter(threads=0)
    with pytest.raises(ValueError, match="'aspect' parameter"):
        S.LearnedSegmenter(aspect=(3.0, 1.0))


@needs_models
def test_exception_learned(learned, tmp_path):
    with pytest.raises(ValueError, match="'frame'"):
        learned.segment_frame(np.zeros((8, 8), np.uint8))
    with pytest.raises(ValueError, match="'box'"):
        learned.roi_probability(np.zeros((8, 8, 3), np.uint8), np.zeros(3))
    (tmp_path / "selfie_landscape.onnx").write_bytes(b"not a model")
    (tmp_path / "pose_landmark_full.onnx").write_bytes(b"not a model")
    with pytest.raises(S.SegmenterError, match="cannot be loaded"):
        S.LearnedSegmenter(models_dir=tmp_path)


# ---------------------------------------------------------------------------------------------- features
@needs_models
def test_feature_greenscreen(clip, learned):
    """Learned masks against the chroma-key truth of the real clip.

    Measured (every 3rd frame, 640 × 360): learned IoU median 0.91, min 0.89 (MediaPipe's own pose pipeline:
    0.914 / 0.903); on the green, the model's outline lies about one pixel outside the true one (docs/segment.md).
    A static green screen is background subtraction's best case (median: 0.88 here), so no ranking is asserted."""
    frames, _, truth = clip
    idx = np.arange(0, len(frames), EVERY)
    scores = iou(learned.segment(frames[idx]), truth[idx])
    median = iou(S.segment_frames(frames, "median"), truth)[idx]
    print(f"learned IoU median {np.median(scores):.3f} min {scores.min():.3f}; "
          f"median background IoU median {np.median(median):.3f}")
    assert np.median(scores) >= 0.90 and scores.min() >= 0.87


@needs_models
def test_feature_threshold_tightens(clip, learned):
    """A higher probability threshold gives a smaller mask inside the lower one's (same probabilities)."""
    frames, _, truth = clip
    tight = S.LearnedSegmenter(threshold=0.8)
    for t in (0, 40):
        lo, hi = learned.segment_frame(frames[t]), tight.segment_frame(frames[t])
        assert hi.mask.sum() < lo.mask.sum() and not (hi.mask & ~lo.mask).any()
        np.testing.assert_array_equal(lo.probability, hi.probability)


@needs_models
def test_feature_moving_camera(clip, learned):
    """The real person over a background that pans 9 px per frame: background subtraction has no background to
    find, the learned backend segments each frame on its own."""
    frames, alpha, truth = clip
    idx = np.arange(0, len(frames), EVERY)
    moving = panning_composite(frames[idx], alpha[idx], pan_px=9 * EVERY)
    scores = iou(learned.segment(moving), truth[idx])
    bg = {name: iou(S.segment_frames(moving, name), truth[idx]) for name in ("median", "mog2")}
    print(f"panning: learned IoU median {np.median(scores):.3f} min {scores.min():.3f}; "
          + "; ".join(f"{k} median {np.median(v):.3f}" for k, v in bg.items()))
    assert np.median(scores) >= 0.85 and scores.min() >= 0.75
    for name, v in bg.items():
        assert np.median(v) <= 0.5, f"{name} should fail on a moving camera, got IoU median {np.median(v):.3f}"


@needs_models
def test_feature_no_person(learned):
    rng = np.random.default_rng(3)
    from segment_helpers import textured_panorama

    scene = textured_panorama(360, 640, seed=5)
    noisy = np.clip(scene + rng.normal(0, 3, scene.shape), 0, 255).astype(np.uint8)
    r = learned.segment_frame(noisy)
    assert not r.mask.any(), f"a person found in an empty scene (presence {r.presence:.2f})"


# ---------------------------------------------------------------------------------------------- torch-free
def test_segment_never_imports_torch(tmp_path):
    code = textwrap.dedent("""
        import sys
        import numpy as np
        from torchsil.runtime import segment as S
        masks = S.segment_frames(np.zeros((2, 36, 64, 3), np.uint8), S.default_segmenter())
        leaked = sorted(m for m in sys.modules if m == "torch" or m.startswith("torch."))
        assert not leaked, leaked
        print("ok")
    """)
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_person_in_window_vs_full_frame():
    """The windowed component pass against the full-frame video.largest_person_component (the reference)."""
    from torchsil.runtime.video import largest_person_component
    import cv2

    rng = np.random.default_rng(4)
    args = dict(min_area=0.002, max_area=0.9, aspect=(0.2, 20.0), fill_holes=True, max_hole=0.03)
    for trial in range(40):
        m = np.zeros((90, 160), np.uint8)
        for _ in range(int(rng.integers(0, 5))):  # blobs with holes, fragments, specks
            c = (int(rng.integers(0, 160)), int(rng.integers(0, 90)))
            cv2.ellipse(m, c, (int(rng.integers(1, 25)), int(rng.integers(1, 40))), 0, 0, 360, 1, -1)
            if rng.random() < 0.5:
                cv2.circle(m, c, int(rng.integers(1, 4)), 0, -1)
        mask = m > 0
        for a in (args, {**args, "min_area": 0.05}, {**args, "max_area": 0.01}):
            ref, _ = largest_person_component(mask, **a)
            np.testing.assert_array_equal(S.person_in_window(mask, **a), ref, err_msg=f"trial {trial} {a}")
