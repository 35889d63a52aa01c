"""torchsil.runtime.segment: the backends on the green-screen clip (chroma-key truth), on a panning camera, the
crop geometry against a slow reference, argument errors, and a torch-free import."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from segment_helpers import REPO, iou, iou_loop, load_clip
from torchsil.runtime.composite import jpeg, panning_composite, shaking_composite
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


def test_content_matches_letterbox():
    for h, w in ((360, 640), (100, 100), (720, 1280), (480, 360), (37, 301)):
        _, content = S._letterbox(np.zeros((h, w, 3), np.uint8), (144, 256))
        assert S.LearnedSegmenter._content(h, w) == content, (h, w)


def test_letterbox():
    frame = np.full((100, 100, 3), 200, np.uint8)  # square into 144 × 256: pillar-boxed
    out, (r0, r1, c0, c1) = S._letterbox(frame, (144, 256))
    assert out.shape == (144, 256, 3) and (r0, r1) == (0, 144) and (c0, c1) == (56, 200)
    assert (out[:, :c0] == 0).all() and (out[:, c1:] == 0).all() and (out[:, c0:c1] == 200).all()


def test_window_warp_vs_full_frame():
    """warp_to_window (the fast path: only the crop's footprint) against the full-frame inverse warp."""
    import cv2

    rng = np.random.default_rng(2)
    values = rng.random((32, 32)).astype(np.float32)
    H, W = 90, 160
    for box in ([40, 10, 70, 90], [-20, -30, 25, 40], [140, 60, 200, 130], [10.5, 20.25, 33.75, 61.0]):
        M = S.roi_transform(np.array(box, float), 1.25, 32)
        full = cv2.warpAffine(values, M, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        y0, y1, x0, x1 = S.crop_window(M, 32, H, W)
        win = S.warp_to_window(values, M, (y0, y1, x0, x1))
        np.testing.assert_allclose(win, full[y0:y1, x0:x1], atol=1e-6, err_msg=str(box))
        outside = full.copy()
        outside[y0:y1, x0:x1] = 0
        assert not outside.any(), f"the crop's footprint reaches outside crop_window for box {box}"
    M = S.roi_transform(np.array([500, 500, 540, 560.0]), 1.25, 32)  # the crop misses the frame
    assert S.crop_window(M, 32, H, W) == (0, 1, 0, 1)


def test_landmark_roi():
    lm = np.zeros((39, 2))
    lm[33], lm[34] = (100.0, 200.0), (103.0, 196.0)  # hips centre, and 5 px away the body-enclosing point
    np.testing.assert_allclose(S.landmark_roi(lm), [95, 195, 105, 205])
    lm[34] = lm[33]
    assert S.landmark_roi(lm) is None
    # with the crop scale, the ROI frames the circle as MediaPipe does: side 1.25 × 2 × |34 − 33|
    M = S.roi_transform(np.array([95.0, 195.0, 105.0, 205.0]), 1.25, 256)
    assert 256 / M[0, 0] == pytest.approx(12.5)


def guided_filter_loop(I, p, r, eps):
    """Slow reference of S.guided_filter: He et al.'s algorithm 1 with explicit windows clipped to the image."""
    h, w = I.shape
    a, b = np.zeros((h, w)), np.zeros((h, w))
    for y in range(h):
        for x in range(w):
            wi = I[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1].astype(np.float64)
            wp = p[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1].astype(np.float64)
            cov = (wi * wp).mean() - wi.mean() * wp.mean()
            a[y, x] = cov / (wi.var() + eps)
            b[y, x] = wp.mean() - a[y, x] * wi.mean()
    q = np.zeros((h, w))
    for y in range(h):
        for x in range(w):
            sl = (slice(max(0, y - r), y + r + 1), slice(max(0, x - r), x + r + 1))
            q[y, x] = a[sl].mean() * I[y, x] + b[sl].mean()
    return q


def test_guided_filter_vs_loop():
    rng = np.random.default_rng(5)
    for r, eps in ((1, 1e-2), (2, 1e-3), (3, 1e-1)):
        I = rng.random((13, 17)).astype(np.float32)
        p = rng.random((13, 17)).astype(np.float32)
        np.testing.assert_allclose(S.guided_filter(I, p, r, eps), guided_filter_loop(I, p, r, eps), atol=2e-4)


def test_guided_filter_moves_outline_onto_edge():
    """A soft mask whose 0.5 contour lies 2 px outside a sharp image edge: the filtered one lies on the edge;
    without an edge in the guide (flat image) the contour stays where it was."""
    x = np.arange(40, dtype=np.float32)
    guide = np.tile(np.where(x < 20, 0.2, 0.8).astype(np.float32), (30, 1))  # person dark, background light
    soft = np.tile(np.clip((22.5 - x) / 4 + 0.5, 0, 1).astype(np.float32), (30, 1))  # 0.5 at x = 22.5
    q = S.guided_filter(guide, soft, 3, 1e-3)
    def contour(m):  # where row 15 crosses 0.5, linearly interpolated between pixels
        k = int(np.argmax(m[15] < 0.5))
        return k - 1 + (m[15, k - 1] - 0.5) / (m[15, k - 1] - m[15, k])

    assert contour(soft) == pytest.approx(22.5)
    assert 19.5 <= contour(q) <= 22.1  # pulled towards the edge (part of the way: r = 3 against a 2.5 px offset)
    wide = S.guided_filter(guide, soft, 8, 1e-3)
    assert 19.5 <= contour(wide) <= 21.0  # a larger window reaches further
    flat = S.guided_filter(np.full_like(guide, 0.5), soft, 3, 1e-3)
    np.testing.assert_array_equal(flat[15] > 0.5, soft[15] > 0.5)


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
    with pytest.raises(TypeError, match="'track' parameter"):
        S.LearnedSegmenter(track=1)
    with pytest.raises(ValueError, match="'refine_radius' parameter"):
        S.LearnedSegmenter(refine_radius=0.0)
    with pytest.raises(ValueError, match="'candidates' parameter"):
        S.LearnedSegmenter(candidates=0)
    with pytest.raises(TypeError, match="'zoom' parameter"):
        S.LearnedSegmenter(zoom="yes")
    with pytest.raises(ValueError, match="'coarse_low' parameter"):
        S.LearnedSegmenter(coarse_low=0.6)


@needs_models
def test_exception_learned(learned, tmp_path):
    with pytest.raises(ValueError, match="'frame'"):
        learned.segment_frame(np.zeros((8, 8), np.uint8))
    with pytest.raises(ValueError, match="'box'"):
        learned.roi_probability(np.zeros((8, 8, 3), np.uint8), np.zeros(3))
    with pytest.raises(ValueError, match="'roi'"):
        learned.segment_frame(np.zeros((8, 8, 3), np.uint8), roi=np.zeros(3))
    (tmp_path / "selfie_landscape.onnx").write_bytes(b"not a model")
    (tmp_path / "pose_landmark_full.onnx").write_bytes(b"not a model")
    with pytest.raises(S.SegmenterError, match="cannot be loaded"):
        S.LearnedSegmenter(models_dir=tmp_path)


# ---------------------------------------------------------------------------------------------- features
@needs_models
def test_feature_greenscreen(clip, learned):
    """Learned masks against the luma-refined chroma-key truth of the real clip (torchsil.runtime.greenscreen).

    Measured (every 3rd frame, 640 × 360): learned IoU median 0.987, min 0.970. Against the colour key alone
    (the truth before, whose edge sits 2–4 720p pixels inside the person: docs/guides/segmentation.md) 0.91 / 0.89.
    A static green screen is background subtraction's best case (median: 0.96 here), so no ranking is
    asserted."""
    frames, _, truth = clip
    idx = np.arange(0, len(frames), EVERY)
    scores = iou(learned.segment(frames[idx]), truth[idx])
    median = iou(S.segment_frames(frames, "median"), truth)[idx]
    print(f"learned IoU median {np.median(scores):.3f} min {scores.min():.3f}; "
          f"median background IoU median {np.median(median):.3f}")
    assert np.median(scores) >= 0.95 and scores.min() >= 0.93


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
def test_feature_tracking(clip, learned):
    """In a clip, stage 1 runs on the first frame only; a frame without the person is empty and the next one
    detects afresh; tracking and frame-by-frame segmentation agree (both near the truth)."""
    frames, _, truth = clip
    video = frames[:24].copy()
    video[10] = 120  # the person is gone for one frame
    outs = list(learned.stream(video))
    assert [t for t, o in enumerate(outs) if o.detected] == [0, 10, 11]
    assert not outs[10].mask.any() and outs[10].next_roi is None
    assert all(o.next_roi is not None for t, o in enumerate(outs) if t != 10)
    tracked = np.stack([o.mask for o in outs])
    np.testing.assert_array_equal(tracked, learned.segment(video))
    alone = S.LearnedSegmenter(track=False).segment(video)
    keep = np.arange(24) != 10
    a, b = iou(tracked[keep], truth[:24][keep]), iou(alone[keep], truth[:24][keep])
    print(f"tracked IoU median {np.median(a):.3f}, frame by frame {np.median(b):.3f}")
    assert np.median(a) >= 0.9 and np.median(b) >= 0.9 and np.median(iou(tracked[keep], alone[keep])) >= 0.95


@needs_models
def test_feature_shaking_camera(clip, learned):
    """A hand-held camera: the background pans, jumps up to 15 px up and down each frame, JPEG-compressed.

    Measured (all 83 frames): tracked and refined IoU median 0.98, min 0.95. Frame by frame (no tracking) the
    selfie stage merges background clutter with the person in some frames and loses them (min IoU 0.00)."""
    frames, alpha, truth = clip
    video = jpeg(shaking_composite(frames, alpha, seed=1))
    scores = iou(learned.segment(video), truth)
    print(f"shaking camera: learned IoU median {np.median(scores):.3f} min {scores.min():.3f}")
    assert np.median(scores) >= 0.95 and scores.min() >= 0.85


@needs_models
def test_feature_refine(clip, learned):
    """The guided-filter refinement puts the outline on the image's edges: better IoU on a composite (whose truth
    is exactly the pasted person), the same probability where refinement is off."""
    frames, alpha, truth = clip
    idx = np.arange(0, len(frames), EVERY)
    moving = panning_composite(frames[idx], alpha[idx], pan_px=9 * EVERY, seed=4)
    plain = S.LearnedSegmenter(refine=False)
    a, b = iou(learned.segment(moving), truth[idx]), iou(plain.segment(moving), truth[idx])
    print(f"refined IoU median {np.median(a):.3f}, raw {np.median(b):.3f}")
    assert np.median(a) >= np.median(b) + 0.005


@needs_models
def test_feature_low_contrast_detection(shared_data, learned):
    """Over a dark background like the trousers (first frame of the "mirrored, dark background" composite as
    bench_segment.py made it before the luma-refined truth: colour key alone, plain alpha blend), the selfie
    stage is sure of the head only (p > 0.5 boxes 33 × 38 px) and the pose model finds no person in a crop around
    it: the lower threshold (coarse_low) boxes the body (as the zoomed pass would, after it). A marginal frame:
    on today's composite (luma-refined key, :func:`torchsil.runtime.composite.paste`) one threshold finds the person."""
    frames, alpha, truth = load_clip(shared_data, key="chroma")
    mirrored = shaking_composite(frames[:, :, ::-1].copy(), alpha[:, :, ::-1].copy(), seed=2, dark=True,
                                 unmix=False)[0]
    found = learned.segment_frame(mirrored)
    single = S.LearnedSegmenter(coarse_low=0.5, zoom=False).segment_frame(mirrored)
    score = iou(found.mask[None], truth[:1, :, ::-1])[0]
    print(f"dark background, first frame: IoU {score:.3f} (presence {found.presence:.2f}); with one threshold "
          f"presence {single.presence:.2f}")
    assert score >= 0.8 and not single.mask.any()

@needs_models
def test_feature_small_person(clip, learned):
    """A person half the clip's size (130 px of a 360 px frame, over a shaking JPEG background): in the first
    frame the whole-frame selfie pass finds nobody; the zoomed pass (3 × 3 tiles at twice the resolution) does."""
    import cv2

    frames, alpha, truth = clip
    T, H, W = alpha.shape
    M = np.float32([[0.5, 0, W / 4], [0, 0.5, H / 4 + 60]])
    small = np.stack([cv2.warpAffine(f, M, (W, H), flags=cv2.INTER_AREA) for f in frames[:3]])
    a = np.stack([cv2.warpAffine(x, M, (W, H), flags=cv2.INTER_LINEAR) for x in alpha[:3]])
    video = jpeg(shaking_composite(small, a, seed=7))
    assert learned.zoomed_probability(video[0]).shape == (288, 512)
    found = learned.segment_frame(video[0])
    lost = S.LearnedSegmenter(zoom=False).segment_frame(video[0])
    score = iou(found.mask[None], (a[:1] >= 0.5))[0]
    print(f"small person, first frame: IoU {score:.3f} zoomed; without zoom presence {lost.presence:.2f}")
    assert score >= 0.85 and not lost.mask.any()


@needs_models
def test_feature_no_person(learned):
    rng = np.random.default_rng(3)
    from torchsil.runtime.composite import textured_panorama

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
    from torchsil.runtime.background import largest_person_component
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
