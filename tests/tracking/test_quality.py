"""Tracking quality: the reprojection IoU (against slow per-frame references) and the lost-run checks of `track`."""
from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest
import torch

from synthetic_video import SyntheticVideo
from torchsil.cli import main
from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.mocap.pose import PoseCodec
from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.render.silhouettes import render_silhouettes, standing_centre
from torchsil.runtime import quality as Q
from torchsil.runtime import framing as F
from torchsil.runtime import video as V
from torchsil.tracking.quality import mask_iou, reference_reprojection_iou, render_poses, reprojection_iou


@pytest.fixture(scope="module")
def walk():
    motion = load_deepmimic("humanoid3d_walk")
    codec = PoseCodec.from_motions([motion])
    return codec, codec.encode(motion)[::6][:6]  # [6, m]


def slow_iou(a: np.ndarray, b: np.ndarray) -> list[float]:
    """IoU frame by frame, pixel by pixel; NaN where b is empty."""
    out = []
    for ra, rb in zip(a, b):
        inter = union = 0
        for pa, pb in zip(ra.ravel().tolist(), rb.ravel().tolist()):
            inter += pa and pb
            union += pa or pb
        out.append(float("nan") if not rb.any() else inter / max(union, 1))
    return out


def slow_render(codec, x: torch.Tensor, size: int) -> np.ndarray:
    """One pose at a time, decoded and rendered as build_silhouette_set renders a training frame."""
    out = []
    for t in range(x.shape[0]):
        motion = codec.decode(x[t:t + 1], camera_azimuth_deg=0.0)
        body = body_model(motion.skeleton)
        pts = body_points(motion)
        up = motion.skeleton.up
        cam = Camera(image_size=(size, size))
        out.append(render_silhouettes(pts, body, torch.zeros(1, dtype=pts.dtype), camera=cam, up=up,
                                      height=body.stature, target=standing_centre(pts, body, up))[0].numpy())
    return np.stack(out)


def test_mask_iou_vs_loop():
    g = torch.Generator().manual_seed(0)
    a = torch.rand(5, 9, 7, generator=g) > 0.5
    b = torch.rand(5, 9, 7, generator=g) > 0.6
    b[3] = False  # no observation: NaN
    a[1] = False  # empty render: 0
    np.testing.assert_allclose(mask_iou(a, b).numpy(), slow_iou(a.numpy(), b.numpy()), rtol=0, atol=1e-12)
    with pytest.raises(TypeError, match="'observed'"):
        mask_iou(a, b.float())
    with pytest.raises(ValueError, match="'observed'"):
        mask_iou(a, b[:4])


def test_reprojection_iou_vs_slow_reference(walk):
    codec, x = walk
    size = 48
    truth = slow_render(codec, x, size)
    np.testing.assert_array_equal(render_poses(codec, x, image_size=(size, size)).numpy(), truth)
    # the truth scores 1; a perturbed track scores what the loop says, frame by frame
    assert reprojection_iou(codec, x, truth).tolist() == [1.0] * len(x)
    moved = x.clone()
    moved[:, 4:] += torch.linspace(-0.6, 0.6, x.shape[1] - 4, dtype=x.dtype)
    moved[3:, :2] = torch.tensor([0.0, 1.0], dtype=x.dtype)  # heading turned by 90 degrees
    seen = truth.copy()
    seen[2] = False  # a coasted frame: NaN
    got = reprojection_iou(codec, moved, seen).numpy()
    want = slow_iou(slow_render(codec, moved, size), seen)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.isnan(got[2]) and np.nanmax(got) < 1.0
    # reframed as the video silhouettes are: the render goes through normalise_silhouettes first
    framing = F.Framing(0.7, 0.5, 0.5, size)
    norm_truth = F.normalise_silhouettes(truth, None, size, 0.7, centre=(0.5, 0.5))
    r = slow_render(codec, moved, size)
    want = slow_iou(F.normalise_silhouettes(r, None, size, 0.7, centre=(0.5, 0.5)), norm_truth)
    np.testing.assert_allclose(reprojection_iou(codec, moved, norm_truth, framing=framing).numpy(), want, atol=1e-12)
    assert reprojection_iou(codec, x, norm_truth, framing=framing).min() > 0.97  # the truth, reframed twice


def test_reprojection_iou_exception(walk):
    codec, x = walk
    seen = np.zeros((len(x), 32, 32), bool)
    with pytest.raises(ValueError, match="'silhouettes'"):
        reprojection_iou(codec, x, seen[:2])
    with pytest.raises(TypeError, match="'tracker_or_codec'"):
        reprojection_iou(object(), x, seen)
    with pytest.raises(TypeError, match="'silhouettes'"):
        reprojection_iou(codec, x, seen.astype(np.float32))
    with pytest.raises(ValueError, match="'camera'"):
        reprojection_iou(codec, x, seen, camera=Camera(image_size=(64, 64)))
    with pytest.raises(ValueError, match="'x'"):
        reprojection_iou(codec, torch.full_like(x, float("nan")), seen)
    with pytest.raises(TypeError, match="'framing'"):
        reprojection_iou(codec, x, seen, framing=(0.8, 0.5, 0.5))
    with pytest.raises(ValueError, match="'framing'"):
        reprojection_iou(codec, x, seen, framing=F.Framing(size=64))


def test_reference_reprojection_iou(walk):
    codec, x = walk
    seen = render_poses(codec, x, image_size=(40, 40))
    ref = reference_reprojection_iou(codec, x, seen, camera=Camera(image_size=(40, 40)), per_frame=True)
    assert ref["median"] == ref["p10"] == 1.0 and ref["frac_below"] == 0.0 and ref["frames"] == len(x)
    assert len(ref["iou"]) == len(x)
    assert "iou" not in reference_reprojection_iou(codec, x, seen)


# ------------------------------------------------------------------------------------------ lost-run checks
def person_masks(T: int = 6, H: int = 60, W: int = 80) -> np.ndarray:
    m = np.zeros((T, H, W), bool)
    m[:, 10:50, 35:45] = True
    return m


def test_check_masks_thresholds():
    m = person_masks()
    found = m.reshape(len(m), -1).any(1)
    assert Q.check_masks(m, found) is None
    assert "no person" in Q.check_masks(np.zeros_like(m), np.zeros(len(m), bool))
    white = np.ones_like(m)
    assert "every mask covers the whole frame" in Q.check_masks(white, found)
    # a box spanning the frame is "whole frame" even with holes; 9 of 10 is "nearly every", 8 of 10 passes
    spanning = np.zeros((1, 60, 80), bool)
    spanning[0, 0] = spanning[0, -1] = spanning[0, :, 0] = spanning[0, :, -1] = True
    assert Q.full_frame_masks(spanning).tolist() == [True]
    mixed = np.concatenate([np.ones((9, 60, 80), bool), person_masks(1)])
    assert "nearly every mask" in Q.check_masks(mixed, np.ones(10, bool))
    mixed = np.concatenate([np.ones((8, 60, 80), bool), person_masks(2)])
    assert Q.check_masks(mixed, np.ones(10, bool)) is None
    # just under the area threshold, not spanning: not whole-frame
    big = np.zeros((1, 100, 100), bool)
    big[:, 4:96, 4:96] = True  # 84.6 % of the pixels, 92 % of each side
    assert Q.full_frame_masks(big).tolist() == [False]
    big[:, 3:97, 3:97] = True  # 88 %
    assert Q.full_frame_masks(big).tolist() == [True]


def test_check_track_thresholds():
    found = np.ones(10, bool)
    found[0] = False
    active = np.full(10, 1e-3)
    good_iou = np.full(10, 0.7)
    assert Q.check_track(found, active, good_iou) == []
    assert Q.check_track(found, active, None) == []
    dead = active.copy()
    dead[:10] = 0.0
    dead[5] = 1.0  # 8 of 9 found frames dead: 89 % < 90 %
    assert Q.check_track(found, dead, good_iou) == []
    dead[5] = 0.0
    (w,) = Q.check_track(found, dead, good_iou)
    assert "9 of 9 frames" in w and "kernel activity" in w
    assert Q.check_track(found, active * 1e-4, good_iou, activity_floor=1e-6) != []
    low = np.full(10, 0.29)
    (w,) = Q.check_track(found, active, low)
    assert "median reprojection IoU is 0.29" in w
    assert Q.check_track(found, active, np.full(10, 0.31)) == []
    assert Q.check_track(found, active, np.full(10, np.nan)) == []  # no IoU (no torch): no IoU warning


def test_iou_summary_vs_numpy():
    rng = np.random.default_rng(0)
    v = rng.uniform(0, 1, 50)
    v[[3, 7]] = np.nan
    s = Q.iou_summary(v)
    f = v[np.isfinite(v)]
    assert s["frames"] == 48
    assert s["median"] == pytest.approx(np.median(f), abs=1e-4)
    assert s["p10"] == pytest.approx(np.sort(f)[4] + 0.7 * (np.sort(f)[5] - np.sort(f)[4]), abs=1e-4)
    assert s["frac_below"] == pytest.approx(np.mean(f < 0.5), abs=1e-4)
    assert "no frame" in Q.format_iou_summary(Q.iou_summary(np.full(3, np.nan)))


# ---------------------------------------------------------------------------------------------- the CLI
def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_track_refuses_full_frame_masks(tiny_model, tmp_path, capsys):
    np.savez(tmp_path / "white.npz", masks=np.ones((8, 60, 80), bool))
    rc = main(["track", "--model", str(tiny_model), "--masks", str(tmp_path / "white.npz"), "--out",
               str(tmp_path / "o.bvh"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "whole frame" in err and "white.npz" in err
    assert not (tmp_path / "o.bvh").exists()


def test_track_frames_folder_matches_video(tiny_model, synthetic_video: SyntheticVideo, tmp_path, capsys):
    frames, _ = V.read_video(synthetic_video.path, 14)
    folder = tmp_path / "shots"
    folder.mkdir()
    for t, f in enumerate(frames):
        cv2.imwrite(str(folder / f"shot{t}.png"), f)  # natural order: shot2 before shot10
    common = ["--model", str(tiny_model), "--segmenter", "median", "--fps", "15", "--quiet"]
    assert main(["track", "--frames", str(folder), "--out", str(tmp_path / "f.bvh"), *common]) == 0
    assert main(["track", "--video", str(synthetic_video.path), "--max-frames", "14", "--out",
                 str(tmp_path / "v.bvh"), *common]) == 0
    a, b = np.load(tmp_path / "f.npz"), np.load(tmp_path / "v.npz")
    np.testing.assert_array_equal(a["x"], b["x"])
    np.testing.assert_array_equal(a["reprojection_iou"], b["reprojection_iou"])
    rows = _rows(tmp_path / "f.csv")
    iou = np.array([float(r["reprojection_iou"]) if r["reprojection_iou"] else np.nan for r in rows])
    np.testing.assert_allclose(iou, a["reprojection_iou"], atol=1e-4, equal_nan=True)
    assert np.isfinite(a["reprojection_iou"][a["found"]]).all() and np.isnan(a["reprojection_iou"][~a["found"]]).all()
    capsys.readouterr()
    # a folder of images of two sizes
    cv2.imwrite(str(folder / "shot99.png"), frames[0][:100])
    rc = main(["track", "--frames", str(folder), "--out", str(tmp_path / "g.bvh"), *common])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "one size" in err and "shot99.png" in err and len(err.splitlines()) == 1


def test_track_background_flag_deprecated(tiny_model, synthetic_video: SyntheticVideo, tmp_path, capsys):
    common = ["--model", str(tiny_model), "--video", str(synthetic_video.path), "--max-frames", "8", "--quiet"]
    assert main(["track", *common, "--background", "mog2", "--out", str(tmp_path / "a.bvh")]) == 0
    err = capsys.readouterr().err
    assert "--background is deprecated" in err and "--segmenter mog2" in err
    assert main(["track", *common, "--segmenter", "mog2", "--out", str(tmp_path / "b.bvh")]) == 0
    np.testing.assert_array_equal(np.load(tmp_path / "a.npz")["x"], np.load(tmp_path / "b.npz")["x"])
    rc = main(["track", *common, "--segmenter", "median", "--background", "mog2", "--out", str(tmp_path / "c.bvh")])
    assert rc == 2 and "contradicts" in capsys.readouterr().err
    np.savez(tmp_path / "m.npz", masks=synthetic_video.truth[:4])
    rc = main(["track", "--model", str(tiny_model), "--masks", str(tmp_path / "m.npz"), "--segmenter", "mog2",
               "--out", str(tmp_path / "d.bvh"), "--quiet"])
    assert rc == 2 and "--masks are used as they are" in capsys.readouterr().err


def test_track_warns_when_lost(tiny_model, tmp_path, capsys):
    """Wide flat bars: person-sized components, but no body; the outputs are written, with a warning."""
    m = np.zeros((10, 120, 160), bool)
    for t in range(10):
        m[t, 60 + t:66 + t, 10:150] = True
    np.savez(tmp_path / "bars.npz", masks=m)
    rc = main(["track", "--model", str(tiny_model), "--masks", str(tmp_path / "bars.npz"), "--out",
               str(tmp_path / "lost.bvh"), "--quiet"])  # not bars.bvh: its .npz would be the input
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 0 and (tmp_path / "lost.csv").exists()
    warnings = [line for line in err if line.startswith("torchsil track: warning:")]
    assert warnings and len(warnings) == len(err), err
    iou = np.load(tmp_path / "lost.npz")["reprojection_iou"]
    assert np.nanmedian(iou) < Q.LOW_IOU_MEDIAN or any("kernel activity" in w for w in warnings)


def test_track_onnx_without_renderer_writes_nan(tiny_export, synthetic_video: SyntheticVideo, tmp_path, capsys):
    np.savez(tmp_path / "masks.npz", masks=synthetic_video.truth[:12])
    rc = main(["track", "--onnx", str(tiny_export), "--masks", str(tmp_path / "masks.npz"), "--out",
               str(tmp_path / "o.bvh"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert err.count("reprojection IoU needs torch") == 1
    assert np.isnan(np.load(tmp_path / "o.npz")["reprojection_iou"]).all()
    assert all(r["reprojection_iou"] == "" for r in _rows(tmp_path / "o.csv"))
