"""torchsil.runtime.video: reading, background subtraction with shadows, person component, framing, mask folders."""
from __future__ import annotations

import subprocess
import sys
from collections import deque
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from synthetic_video import ABSENT, SyntheticVideo
from torchsil.runtime import background as B
from torchsil.runtime import framing as F
from torchsil.runtime import video as V

REPO = Path(__file__).resolve().parents[2]


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-frame intersection over union of [T, H, W] bool masks (1 where both are empty)."""
    inter = (a & b).reshape(len(a), -1).sum(1)
    union = (a | b).reshape(len(a), -1).sum(1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


# ------------------------------------------------------------------------------------------------ slow references

def ref_foreground(frame, bg, threshold, noise_factor, shadow_ratio, shadow_chroma, highlight_ratio):
    """Pixel loop of foreground_mask's rule."""
    H, W, _ = frame.shape
    f, b = frame.astype(np.float64), bg.astype(np.float64)
    dist = np.zeros((H, W))
    for i in range(H):
        for j in range(W):
            dist[i, j] = np.sqrt(((f[i, j] - b[i, j]) ** 2).sum())
    tau = max(threshold, noise_factor * 1.4826 * np.median(dist))
    out = np.zeros((H, W), bool)
    for i in range(H):
        for j in range(W):
            if dist[i, j] <= tau:
                continue
            sf, sb = f[i, j].sum() + 1e-3, b[i, j].sum() + 1e-3
            ratio = sf / sb
            chroma = abs(f[i, j, 2] / sf - b[i, j, 2] / sb) + abs(f[i, j, 1] / sf - b[i, j, 1] / sb)
            lit = shadow_ratio[0] <= ratio <= shadow_ratio[1] or 1.0 < ratio <= highlight_ratio
            out[i, j] = not (lit and chroma <= shadow_chroma)
    return out


def ref_components(mask: np.ndarray, connectivity: int) -> list[set[tuple[int, int]]]:
    """Connected components of the True pixels by breadth-first search."""
    H, W = mask.shape
    steps = [(-1, 0), (1, 0), (0, -1), (0, 1)]
    if connectivity == 8:
        steps += [(-1, -1), (-1, 1), (1, -1), (1, 1)]
    seen = np.zeros_like(mask)
    comps = []
    for i in range(H):
        for j in range(W):
            if mask[i, j] and not seen[i, j]:
                comp, queue = set(), deque([(i, j)])
                seen[i, j] = True
                while queue:
                    y, x = queue.popleft()
                    comp.add((y, x))
                    for dy, dx in steps:
                        yy, xx = y + dy, x + dx
                        if 0 <= yy < H and 0 <= xx < W and mask[yy, xx] and not seen[yy, xx]:
                            seen[yy, xx] = True
                            queue.append((yy, xx))
                comps.append(comp)
    return comps


def ref_fill_holes(mask: np.ndarray, max_hole: int) -> np.ndarray:
    """Fill 4-connected background regions not touching the border with at most max_hole pixels."""
    H, W = mask.shape
    out = mask.copy()
    for comp in ref_components(~mask, 4):
        border = any(y in (0, H - 1) or x in (0, W - 1) for y, x in comp)
        if not border and len(comp) <= max_hole:
            for y, x in comp:
                out[y, x] = True
    return out


def ref_normalise(mask: np.ndarray, size: int, fill: float, centre=(0.5, 0.5), sub: int = 8) -> np.ndarray:
    """Area sampling: an output pixel is True when at least half of it (sub × sub samples) maps onto the mask."""
    ys, xs = np.nonzero(mask)
    y0, y1 = ys.min(), ys.max() + 1
    cx, cy = xs.mean() + 0.5, 0.5 * (y0 + y1)
    s = fill * size / (y1 - y0)
    out = np.zeros((size, size), bool)
    offs = (np.arange(sub) + 0.5) / sub
    for i in range(size):
        for j in range(size):
            hits = 0
            for dv in offs:
                for du in offs:
                    u = (j + du - centre[0] * size) / s + cx
                    v = (i + dv - centre[1] * size) / s + cy
                    c, r = int(np.floor(u)), int(np.floor(v))
                    if 0 <= r < mask.shape[0] and 0 <= c < mask.shape[1] and mask[r, c]:
                        hits += 1
            out[i, j] = hits >= sub * sub / 2
    return out


# ------------------------------------------------------------------------------------------------ tests

def test_import_is_torch_free():
    code = "import sys, torchsil.runtime.video; assert 'torch' not in sys.modules, sorted(m for m in sys.modules if 'torch' in m)"
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stderr


def test_feature_synthetic_video(synthetic_video: SyntheticVideo, artifacts):
    frames, fps = V.read_video(synthetic_video.path)
    truth = synthetic_video.truth
    assert frames.shape == truth.shape + (3,) and frames.dtype == np.uint8
    assert fps == pytest.approx(synthetic_video.fps)
    track = B.extract_silhouettes(frames)
    assert len(track) == len(truth)
    assert track.masks.shape == truth.shape and track.masks.dtype == np.bool_
    assert track.boxes.shape == (len(truth), 4) and track.found.shape == (len(truth),)
    present = truth.reshape(len(truth), -1).any(1)
    np.testing.assert_array_equal(track.found, present)  # absent frame marked, not dropped
    assert not track.found[ABSENT] and not track.masks[ABSENT].any() and not track.boxes[ABSENT].any()
    scores = iou(track.masks, truth)[present]
    assert scores.min() >= 0.9, f"IoU per frame: min {scores.min():.3f}, mean {scores.mean():.3f}"
    # boxes are the masks' boxes
    for t in np.flatnonzero(track.found):
        ys, xs = np.nonzero(track.masks[t])
        assert track.boxes[t].tolist() == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
    # the median background is the clean one (up to sensor noise and MJPG)
    err = np.abs(track.background.astype(int) - synthetic_video.background.astype(int)).mean()
    assert err < 4.0
    # a picture to look at: frame, extracted silhouette in green, misses blue, false alarms red
    rows = []
    for t in (0, ABSENT - 5, ABSENT, len(truth) - 1):
        ov = frames[t].copy()
        ov[track.masks[t] & truth[t]] = (0, 200, 0)
        ov[truth[t] & ~track.masks[t]] = (255, 0, 0)
        ov[track.masks[t] & ~truth[t]] = (0, 0, 255)
        rows.append(np.hstack([frames[t], ov]))
    cv2.imwrite(str(artifacts / "video_synthetic_overlay.png"), np.vstack(rows))


def test_feature_mog2_synthetic(synthetic_video: SyntheticVideo):
    frames, _ = V.read_video(synthetic_video.path)
    track = B.extract_silhouettes(frames, method="mog2")
    truth = synthetic_video.truth
    present = truth.reshape(len(truth), -1).any(1)
    assert not track.found[ABSENT]
    scores = iou(track.masks, truth)[present]
    assert np.median(scores) >= 0.8, f"MOG2 IoU median {np.median(scores):.3f}"


def test_feature_real_video(shared_data, artifacts):
    path = shared_data / "video" / "cg_greenscreen_character_walking_short.avi"
    frames, fps = V.read_video(path, max_height=360)
    assert frames.shape[1] == 360 and fps == pytest.approx(30.0)
    track = B.extract_silhouettes(frames)
    assert track.found.mean() >= 0.9
    b = track.boxes[track.found]
    h, w = b[:, 3] - b[:, 1], b[:, 2] - b[:, 0]
    aspect = h / w
    assert np.all((aspect > 1.2) & (aspect < 6.0)), aspect
    assert np.median(h) > 0.5 * frames.shape[1]  # a person most of the frame's height, shadow not included
    assert np.ptp(b[:, 3]) <= 0.05 * frames.shape[1]  # feet on one floor line: the shadow is not attached
    centre_u = 0.5 * (b[:, 0] + b[:, 2])
    assert centre_u[-1] < centre_u[0] - 0.3 * frames.shape[2]  # walks right to left across the frame
    norm = F.normalise_silhouettes(track.masks, track.found)
    assert norm.shape == (len(frames), 128, 128)
    rows = []
    for t in np.linspace(0, len(frames) - 1, 4).round().astype(int):
        ov = frames[t].copy()
        ov[track.masks[t]] = (0.5 * ov[track.masks[t]] + (0, 0, 127)).astype(np.uint8)
        x0, y0, x1, y1 = (int(v) for v in track.boxes[t])
        cv2.rectangle(ov, (x0, y0), (x1 - 1, y1 - 1), (255, 0, 0), 1)
        small = cv2.cvtColor(norm[t].astype(np.uint8) * 255, cv2.COLOR_GRAY2BGR)
        small = cv2.resize(small, (360, 360), interpolation=cv2.INTER_NEAREST)
        rows.append(np.hstack([ov, small]))
    cv2.imwrite(str(artifacts / "video_real_overlay.png"), np.vstack(rows))


def test_background_chunked_median_vs_direct():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(61, 30, 2000, 3), dtype=np.uint8)  # several row blocks
    bg = B.estimate_background(frames, samples=61)
    np.testing.assert_array_equal(bg, np.round(np.median(frames, axis=0)).astype(np.uint8))
    few = B.estimate_background(frames, samples=3)  # frames 0, 30, 60
    np.testing.assert_array_equal(few, np.median(frames[[0, 30, 60]], axis=0).astype(np.uint8))


def test_foreground_mask_vs_loop():
    rng = np.random.default_rng(1)
    bg = rng.integers(30, 220, size=(12, 15, 3), dtype=np.uint8)
    frame = np.clip(bg + rng.normal(0, 3, bg.shape), 0, 255).astype(np.uint8)
    frame[2:6, 3:9] = (40, 200, 90)  # an object
    frame[7:11, 2:8] = (bg[7:11, 2:8] * 0.55).astype(np.uint8)  # a shadow
    frame[7:11, 10:14] = np.clip(bg[7:11, 10:14] * 1.4, 0, 255).astype(np.uint8)  # a lit patch
    frame[0, 0] = (bg[0, 0] * 0.1).astype(np.uint8)  # far too dark for a shadow: foreground
    for args in [(30.0, 4.0, (0.3, 0.97), 0.06, 2.0), (10.0, 0.0, (0.5, 0.9), 0.02, 1.0),
                 (60.0, 8.0, (0.2, 0.97), 0.0, 2.0)]:
        fast = B.foreground_mask(frame, bg, threshold=args[0], noise_factor=args[1], shadow_ratio=args[2],
                                 shadow_chroma=args[3], highlight_ratio=args[4])
        np.testing.assert_array_equal(fast, ref_foreground(frame, bg, *args))
    fg = B.foreground_mask(frame, bg)
    assert fg[2:6, 3:9].all() and not fg[7:11, 2:8].any() and fg[0, 0]
    lit = fg[7:11, 10:14]
    assert not lit[(bg[7:11, 10:14].astype(int) * 1.4 < 255).all(-1)].any()  # unsaturated lit pixels: background


def test_largest_component_vs_bfs():
    rng = np.random.default_rng(2)
    for _ in range(5):
        mask = cv2.GaussianBlur(rng.random((40, 50)), (0, 0), 1.5) > 0.52
        person, box = B.largest_person_component(mask, min_area=0.0, max_area=1.0, aspect=(0.01, 100.0),
                                                 merge_fraction=1.0, fill_holes=False)
        comps = ref_components(mask, 8)
        sizes = sorted(len(c) for c in comps)
        if len(sizes) > 1 and sizes[-1] == sizes[-2]:
            continue  # a tie: either is right
        best = max(comps, key=len)
        expect = np.zeros_like(mask)
        for y, x in best:
            expect[y, x] = True
        np.testing.assert_array_equal(person, expect)
        ys, xs = np.nonzero(expect)
        assert box.tolist() == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]


def test_fill_holes_vs_bfs():
    rng = np.random.default_rng(3)
    for _ in range(5):
        mask = cv2.GaussianBlur(rng.random((30, 30)), (0, 0), 1.0) > 0.45
        for max_hole in (0, 3, 20, 1000):
            np.testing.assert_array_equal(B._fill_small_holes(mask, max_hole), ref_fill_holes(mask, max_hole))


def test_component_person_rules():
    mask = np.zeros((100, 100), bool)
    mask[20:80, 40:60] = True  # a 60 x 20 'person'
    mask[82:86, 45:55] = True  # a detached foot overlapping nothing: stays out
    mask[70:76, 58:64] = True  # a fragment overlapping the box: merged
    mask[40:45, 45:50] = False  # a small hole: filled
    mask[2:4, 2:4] = True  # speckle
    person, box = B.largest_person_component(mask, min_area=0.01)
    assert box.tolist() == [40, 20, 64, 80]
    assert person[40:45, 45:50].all() and person[70:76, 58:64].all() and not person[82:86].any()
    assert not person[2:4, 2:4].any()
    _, none = B.largest_person_component(mask, min_area=0.2)  # too small
    assert none is None
    flat = np.zeros((100, 100), bool)
    flat[50:60, 10:90] = True  # a car, not a person
    p, none = B.largest_person_component(flat)
    assert none is None and not p.any()
    _, none = B.largest_person_component(np.zeros((10, 10), bool))
    assert none is None
    kept, _ = B.largest_person_component(mask, min_area=0.01, fill_holes=False)
    assert not kept[40:45, 45:50].any()


def test_refine_edges_recovers_sharp_edge():
    bg = np.full((40, 40, 3), (40, 160, 60), np.uint8)
    frame = bg.copy()
    frame[10:30, 12:28] = (200, 60, 120)
    truth = np.zeros((40, 40), bool)
    truth[10:30, 12:28] = True
    grown = cv2.dilate(truth.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    np.testing.assert_array_equal(B.refine_edges(frame, bg, grown, band=1), truth)
    shrunk = cv2.erode(truth.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    np.testing.assert_array_equal(B.refine_edges(frame, bg, shrunk, band=2), truth)
    np.testing.assert_array_equal(B.refine_edges(frame, bg, grown, band=0), grown)


def test_normalise_pure_translation_is_exact():
    mask = np.zeros((1, 200, 300), bool)
    mask[0, 50:114, 100:120] = True  # 64 tall, 20 wide: fill 0.5 of 128 is scale 1; centroid at column 110
    out = F.normalise_silhouettes(mask, np.array([True]), size=128, fill=0.5)
    expect = np.zeros((128, 128), bool)
    expect[32:96, 54:74] = True
    np.testing.assert_array_equal(out[0], expect)


def test_normalise_vs_area_reference(synthetic_video: SyntheticVideo):
    masks = synthetic_video.truth[[0, 9, 31]]
    for fill, centre in ((0.8, (0.5, 0.5)), (0.6, (0.45, 0.55))):
        fast = F.normalise_silhouettes(masks, size=64, fill=fill, centre=centre)
        for t in range(len(masks)):
            slow = ref_normalise(masks[t], 64, fill, centre)
            score = iou(fast[t][None], slow[None])[0]
            assert score >= 0.9, score
            ys = np.flatnonzero(fast[t].any(1))
            assert abs((ys[-1] + 1 - ys[0]) - fill * 64) <= 1.5


def test_normalise_found_and_inputs(device):
    masks = np.zeros((3, 50, 40), bool)
    masks[0, 10:40, 15:25] = True
    masks[1, 5:45, 5:20] = True
    found = np.array([True, False, False])
    out = F.normalise_silhouettes(masks, found, size=32, fill=0.75)
    assert out.shape == (3, 32, 32) and out.dtype == np.bool_
    assert out[0].any() and not out[1].any() and not out[2].any()
    auto = F.normalise_silhouettes(masks, size=32, fill=0.75)  # found inferred from nonempty masks
    assert auto[1].any() and not auto[2].any()
    ten = F.normalise_silhouettes(torch.from_numpy(masks).to(device), torch.from_numpy(found).to(device),
                                  size=32, fill=0.75)
    np.testing.assert_array_equal(ten, out)
    np.testing.assert_array_equal(F.normalise_silhouettes(masks.astype(np.uint8) * 255, found, 32, 0.75), out)


def test_normalise_matches_renderer_framing():
    """Normalising a high-resolution render reproduces the training renders' framing (measure_framing)."""
    from torchsil.render.body import body_model, body_points
    from torchsil.render.camera import Camera
    from torchsil.mocap.deepmimic import load_deepmimic
    from torchsil.render.silhouettes import render_silhouettes

    motion = load_deepmimic("humanoid3d_walk")
    pts = body_points(motion)[::3]
    T = pts.shape[0]
    body, height = body_model(motion.skeleton), motion.skeleton.height()
    for az in (0.0, 90.0):
        azs = torch.full((T,), az, dtype=pts.dtype)
        lo = render_silhouettes(pts, body, azs, camera=Camera(image_size=(128, 128)), height=height).numpy()
        hi = render_silhouettes(pts, body, azs, camera=Camera(image_size=(512, 512), fill=0.5),
                                height=height).numpy()
        fr = F.measure_framing(lo)
        out = F.normalise_silhouettes(hi, size=128, fill=fr.fill, centre=(fr.centre_u, fr.centre_v))
        got = F.measure_framing(out)
        assert abs(got.fill - fr.fill) * 128 <= 1.0
        assert abs(got.centre_u - fr.centre_u) * 128 <= 1.0 and abs(got.centre_v - fr.centre_v) * 128 <= 1.0
        same = F.normalise_silhouettes(lo, size=128, fill=fr.fill, centre=(fr.centre_u, fr.centre_v))
        assert iou(out, same).mean() >= 0.85  # shapes agree once framed alike (resampling of a 128 px render)


def test_measure_framing():
    masks = np.zeros((3, 100, 80), bool)
    masks[0, 10:90, 30:50] = True
    masks[1, 20:80, 20:40] = True
    fr = F.measure_framing(masks)  # frame 2 is empty: ignored
    assert fr.fill == pytest.approx(0.7)
    assert fr.centre_u == pytest.approx(0.5 * (40 + 30) / 80)
    assert fr.centre_v == pytest.approx(0.5)
    with pytest.raises(ValueError, match="'masks'"):
        F.measure_framing(np.zeros((2, 5, 5), bool))


def test_read_video_options_and_errors(synthetic_video: SyntheticVideo, tmp_path):
    frames, _ = V.read_video(synthetic_video.path, max_frames=5, max_height=144)
    assert frames.shape == (5, 144, 240, 3)
    with pytest.raises(V.VideoError, match="does not exist"):
        V.read_video(tmp_path / "missing.avi")
    with pytest.raises(V.VideoError, match="not a file"):
        V.read_video(tmp_path)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(V.VideoError, match="junk.avi"):
        V.read_video(junk)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    with pytest.raises(V.VideoError, match="empty.mp4"):
        V.read_video(empty)
    with pytest.raises(ValueError, match="'max_frames'"):
        V.read_video(synthetic_video.path, max_frames=0)


def test_video_clip_streams_what_read_video_reads(synthetic_video: SyntheticVideo, tmp_path):
    """VideoClip decodes afresh on each pass, frame by frame, the frames read_video stacks; count() and sample()
    step over the frames they skip and agree with them."""
    frames, fps = V.read_video(synthetic_video.path, max_frames=12, max_height=144)
    clip = V.VideoClip(synthetic_video.path, 12, max_height=144)
    assert clip.fps == fps
    for _ in range(2):  # re-iterable
        np.testing.assert_array_equal(np.stack(list(clip)), frames)
    assert clip.count() == 12 and V.VideoClip(synthetic_video.path).count() == len(synthetic_video.truth)
    np.testing.assert_array_equal(clip.sample([0, 5, 11]), frames[[0, 5, 11]])
    np.testing.assert_array_equal(np.stack(list(V.iter_video(synthetic_video.path, 3))),
                                  V.read_video(synthetic_video.path, 3)[0])
    with pytest.raises(V.VideoError, match="no frame 12"):
        clip.sample([3, 12])
    with pytest.raises(ValueError, match="'indices'"):
        clip.sample([5, 2])
    with pytest.raises(V.VideoError, match="does not exist"):
        V.VideoClip(tmp_path / "missing.avi")  # checked when the clip is made, before any pass
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(V.VideoError, match="junk.avi"):
        V.VideoClip(junk)


def test_load_masks_folder_and_npz(tmp_path):
    rng = np.random.default_rng(4)
    masks = rng.random((12, 20, 30)) > 0.5
    folder = tmp_path / "masks"
    folder.mkdir()
    for t, m in enumerate(masks):
        cv2.imwrite(str(folder / f"frame{t + 1}.png"), m.astype(np.uint8) * 255)  # frame10 after frame9
    (folder / "notes.txt").write_text("ignored")
    np.testing.assert_array_equal(V.load_masks(folder), masks)
    np.savez(tmp_path / "m.npz", masks=masks.astype(np.uint8))
    np.testing.assert_array_equal(V.load_masks(tmp_path / "m.npz"), masks)
    rgba = np.zeros((20, 30, 4), np.uint8)
    rgba[..., :3] = 255
    rgba[..., 3] = masks[0] * 255
    one = tmp_path / "rgba"
    one.mkdir()
    cv2.imwrite(str(one / "a.png"), rgba)
    np.testing.assert_array_equal(V.load_masks(one)[0], masks[0])


def test_load_masks_errors(tmp_path):
    with pytest.raises(V.VideoError, match="do not exist"):
        V.load_masks(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(V.VideoError, match="no .png"):
        V.load_masks(empty)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    cv2.imwrite(str(mixed / "a.png"), np.zeros((10, 10), np.uint8))
    cv2.imwrite(str(mixed / "b.png"), np.zeros((10, 12), np.uint8))
    with pytest.raises(V.VideoError, match="b.png.*one size"):
        V.load_masks(mixed)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "a.png").write_bytes(b"not a png")
    with pytest.raises(V.VideoError, match="a.png"):
        V.load_masks(bad)
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(V.VideoError, match="folder of PNGs or an .npz"):
        V.load_masks(tmp_path / "x.txt")
    np.savez(tmp_path / "nokey.npz", other=np.zeros((2, 3, 3)))
    with pytest.raises(V.VideoError, match="no array 'masks'"):
        V.load_masks(tmp_path / "nokey.npz")
    np.savez(tmp_path / "flat.npz", masks=np.zeros((3, 3)))
    with pytest.raises(V.VideoError, match=r"\[T, H, W\]"):
        V.load_masks(tmp_path / "flat.npz")
    np.savez(tmp_path / "zero.npz", masks=np.zeros((0, 3, 3)))
    with pytest.raises(V.VideoError, match="empty"):
        V.load_masks(tmp_path / "zero.npz")
    (tmp_path / "broken.npz").write_bytes(b"garbage")
    with pytest.raises(V.VideoError, match="broken.npz"):
        V.load_masks(tmp_path / "broken.npz")


def test_exception_arguments():
    frames = np.zeros((2, 8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="'method'"):
        B.extract_silhouettes(frames, method="knn")
    with pytest.raises(ValueError, match=r"'frames' must have shape \[T, H, W, 3\]"):
        B.extract_silhouettes(np.zeros((2, 8, 8), np.uint8))
    with pytest.raises(TypeError, match="'frames' must have dtype uint8"):
        B.extract_silhouettes(frames.astype(np.float32))
    with pytest.raises(ValueError, match="'shadow_ratio'"):
        B.extract_silhouettes(frames, shadow_ratio=(0.9, 0.5))
    with pytest.raises(ValueError, match="'min_area'"):
        B.extract_silhouettes(frames, min_area=0.7)
    with pytest.raises(ValueError, match="'background'"):
        B.extract_silhouettes(frames, method="mog2", background=frames[0])
    with pytest.raises(ValueError, match="'background' must have shape"):
        B.foreground_mask(frames[0], np.zeros((8, 9, 3), np.uint8))
    with pytest.raises(ValueError, match="'found' must have shape"):
        F.normalise_silhouettes(np.zeros((2, 8, 8), bool), np.zeros(3, bool))
    with pytest.raises(ValueError, match="'fill'"):
        F.normalise_silhouettes(np.zeros((2, 8, 8), bool), fill=1.5)
    with pytest.raises(ValueError, match="'centre"):
        F.normalise_silhouettes(np.zeros((2, 8, 8), bool), centre=(0.5, 2.0))
    with pytest.raises(ValueError, match="'window'"):
        B.refine_edges(frames[0], frames[0], np.zeros((8, 8), bool), window=4)
    with pytest.raises(TypeError, match="'masks' must be a numpy.ndarray"):
        F.normalise_silhouettes([[[True]]])


def test_normalisation_transforms_map_box_and_centroid(synthetic_video: SyntheticVideo):
    masks = synthetic_video.truth
    fill, centre, size = 0.7, (0.45, 0.55), 96
    tf = F.normalisation_transforms(masks, size=size, fill=fill, centre=centre)
    assert tf.shape == (len(masks), 2, 3)
    assert np.isnan(tf[ABSENT]).all()
    out = F.normalise_silhouettes(masks, size=size, fill=fill, centre=centre)
    for t in (0, 9, 40):
        ys, xs = np.nonzero(masks[t])
        s, tu, tv = tf[t, 0, 0], tf[t, 0, 2], tf[t, 1, 2]
        assert s * (ys.max() + 1 - ys.min()) == pytest.approx(fill * size)
        assert s * (xs.mean() + 0.5) + tu == pytest.approx(centre[0] * size)
        assert s * 0.5 * (ys.min() + ys.max() + 1) + tv == pytest.approx(centre[1] * size)
        # the mask's pixel centres land inside the normalised silhouette (up to its resampled edge)
        u = np.floor(s * (xs + 0.5) + tu).astype(int)
        v = np.floor(s * (ys + 0.5) + tv).astype(int)
        assert out[t][v.clip(0, size - 1), u.clip(0, size - 1)].mean() > 0.9
