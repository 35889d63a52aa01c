"""`python -m torchsil track` end to end: synthetic video, masks, the real clip, and one-line errors."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from synthetic_video import ABSENT, SyntheticVideo
from torchsil.mocap.bvh import load_bvh
from torchsil.cli import main
from torchsil.tracking.model_io import load_model

REPO = Path(__file__).resolve().parents[2]


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def count_frames(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


def run_main(capsys, *argv) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


@pytest.fixture(scope="module")
def synthetic_run(tiny_model, synthetic_video: SyntheticVideo, tmp_path_factory) -> dict:
    """One `track` run on the synthetic video with an overlay; its outputs. Background subtraction: the learned
    segmenter (the default) does not take the flat-coloured capsule figure for a person."""
    tmp = tmp_path_factory.mktemp("synthetic_run")
    out, overlay = tmp / "walk.bvh", tmp / "walk_overlay.mp4"
    rc = main(["track", "--model", str(tiny_model), "--video", str(synthetic_video.path), "--out", str(out),
               "--overlay", str(overlay), "--segmenter", "median", "--quiet"])  # flat capsule figure: the
    return {"rc": rc, "out": out, "overlay": overlay}


def test_track_synthetic_video_end_to_end(tiny_model, synthetic_video: SyntheticVideo, synthetic_run, artifacts):
    assert synthetic_run["rc"] == 0
    out, overlay = synthetic_run["out"], synthetic_run["overlay"]
    T = len(synthetic_video.truth)
    tracker = load_model(tiny_model)
    motion = load_bvh(out)  # BVH written and read back
    assert motion.num_frames == T
    assert sorted(motion.skeleton.joint_names) == sorted(tracker.codec.skeleton.joint_names)
    assert motion.frame_time == pytest.approx(1.0 / synthetic_video.fps, rel=1e-5)
    rows = read_csv(out.with_suffix(".csv"))
    assert len(rows) == T
    assert [int(r["frame"]) for r in rows] == list(range(T))
    assert rows[ABSENT]["found"] == "0" and rows[ABSENT]["coasted"] == "1"  # no silhouette: coasted, flagged
    assert sum(r["found"] == "1" for r in rows) == T - 1
    data = np.load(out.with_suffix(".npz"))
    assert data["x"].shape == (T, tracker.pose_dim) and np.isfinite(data["x"]).all()
    assert data["activity"].shape[0] == T and data["found"].shape == (T,)
    assert list(data["x_names"]) == list(rows[0].keys())[9:]  # 9 columns before x (reprojection_iou added)
    np.testing.assert_allclose([float(r["heading_cos"]) for r in rows], data["x"][:, 0], atol=1e-5)
    assert count_frames(overlay) == T
    cap = cv2.VideoCapture(str(overlay))
    for _ in range(T // 2):
        ok, frame = cap.read()
    cap.release()
    cv2.imwrite(str(artifacts / "cli_synthetic_overlay_frame.png"), frame)


def test_track_bvh_reads_back_as_tracked_poses(tiny_model, synthetic_video: SyntheticVideo, synthetic_run):
    out = synthetic_run["out"]
    codec = load_model(tiny_model).codec
    motion = load_bvh(out)
    decoded = codec.decode(torch.as_tensor(np.load(out.with_suffix(".npz"))["x"]))
    for j, name in enumerate(codec.skeleton.joint_names):  # the angles in the file are the tracked poses
        k = motion.skeleton.joint_names.index(name)
        n = len(codec.skeleton.rotation_orders[j])
        np.testing.assert_allclose(motion.euler_deg[:, k, :n], decoded.euler_deg[:, j, :n], atol=1e-4,
                                   err_msg=name)


def test_track_masks_npz_and_folder(tiny_model, synthetic_video: SyntheticVideo, tmp_path, capsys):
    truth = synthetic_video.truth
    np.savez_compressed(tmp_path / "masks.npz", masks=truth)
    rc, err = run_main(capsys, "track", "--model", tiny_model, "--masks", tmp_path / "masks.npz", "--out",
                       tmp_path / "a.bvh", "--fps", "25", "--quiet")
    assert rc == 0, err
    assert load_bvh(tmp_path / "a.bvh").num_frames == len(truth)
    assert load_bvh(tmp_path / "a.bvh").frame_time == pytest.approx(0.04)
    folder = tmp_path / "pngs"
    folder.mkdir()
    for t in range(12):
        cv2.imwrite(str(folder / f"m{t}.png"), truth[t].astype(np.uint8) * 255)
    rc, err = run_main(capsys, "track", "--model", tiny_model, "--masks", folder, "--out", tmp_path / "b.bvh",
                       "--overlay", tmp_path / "b.avi", "--quiet")
    assert rc == 0, err
    assert load_bvh(tmp_path / "b.bvh").num_frames == 12
    assert count_frames(tmp_path / "b.avi") == 12
    # given initial poses instead of automatic initialisation
    x = np.load(tmp_path / "a.npz")["x"][:2].astype(np.float32)
    np.save(tmp_path / "init.npy", x)
    rc, err = run_main(capsys, "track", "--model", tiny_model, "--masks", folder, "--out", tmp_path / "c.bvh",
                       "--init", tmp_path / "init.npy", "--quiet")
    assert rc == 0, err
    assert np.load(tmp_path / "c.npz")["start_frame"] == 0


def test_track_real_video(tiny_model, shared_data, tmp_path, capsys):
    video = shared_data / "video" / "cg_greenscreen_character_walking_short.avi"
    out = tmp_path / "real.bvh"
    rc, err = run_main(capsys, "track", "--model", tiny_model, "--video", video, "--out", out, "--max-height",
                       "240", "--overlay", tmp_path / "real.mp4", "--quiet")
    assert rc == 0, err
    rows = read_csv(out.with_suffix(".csv"))
    assert len(rows) == load_bvh(out).num_frames == count_frames(video) == count_frames(tmp_path / "real.mp4")
    assert np.mean([r["found"] == "1" for r in rows]) >= 0.9


def _one_line_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 2
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("torchsil track: error:"), err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_errors_one_line(tiny_model, synthetic_video: SyntheticVideo, tmp_path, capsys):
    out = tmp_path / "o.bvh"
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", tmp_path / "none.mp4", "--out",
                              out, "--quiet"), "none.mp4", "does not exist")
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"\x00garbage" * 50)
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", junk, "--out", out, "--quiet"),
                    "junk.avi")
    empty = tmp_path / "empty_masks"
    empty.mkdir()
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--masks", empty, "--out", out, "--quiet"),
                    "empty_masks")
    np.savez(tmp_path / "blank.npz", masks=np.zeros((5, 40, 40), bool))
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--masks", tmp_path / "blank.npz", "--out",
                              out, "--quiet"), "no person")
    not_model = tmp_path / "model.pt"
    not_model.write_text("not a model")
    _one_line_error(*run_main(capsys, "track", "--model", not_model, "--video", synthetic_video.path, "--out", out,
                              "--quiet"), "model.pt")
    torch.save({"hello": 1}, tmp_path / "dict.pt")
    _one_line_error(*run_main(capsys, "track", "--model", tmp_path / "dict.pt", "--video", synthetic_video.path,
                              "--out", out, "--quiet"), "dict.pt", "not a torchsil model")
    _one_line_error(*run_main(capsys, "track", "--model", tmp_path / "missing.pt", "--video",
                              synthetic_video.path, "--out", out, "--quiet"), "missing.pt")
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", synthetic_video.path, "--out",
                              tmp_path / "o.txt", "--quiet"), ".bvh")
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", synthetic_video.path, "--out",
                              out, "--overlay", tmp_path / "o.gif", "--quiet"), "o.gif")
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", synthetic_video.path, "--out",
                              out, "--init", tmp_path / "no_init.npy", "--quiet"), "--init")
    np.save(tmp_path / "bad_init.npy", np.zeros((3, 2), np.float32))
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", synthetic_video.path, "--out",
                              out, "--init", tmp_path / "bad_init.npy", "--quiet"), "[2, ")
    # a video of the empty background: no person anywhere
    bg_video = tmp_path / "bg.avi"
    writer = cv2.VideoWriter(str(bg_video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 120))
    for _ in range(6):
        writer.write(cv2.resize(synthetic_video.background, (160, 120)))
    writer.release()
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", bg_video, "--out", out,
                              "--quiet"), "no person", "bg.avi")
    assert not out.exists()
    # argparse: both sources given; a usage error is one line and exit 2 like the rest
    _one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", "a.mp4", "--masks", "m", "--out",
                              out), "not allowed with")


def test_module_entry_point_exit_status(tmp_path):
    res = subprocess.run([sys.executable, "-m", "torchsil", "track", "--model", str(tmp_path / "m.pt"), "--video",
                          str(tmp_path / "v.mp4"), "--out", str(tmp_path / "o.bvh"), "--quiet"], cwd=REPO,
                         capture_output=True, text=True, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin",
                                                              "OMP_NUM_THREADS": "1"})
    assert res.returncode == 2
    _one_line_error(res.returncode, res.stderr, "m.pt")


def test_onnx_matches_torch(tiny_model, tiny_export, synthetic_video: SyntheticVideo, tmp_path_factory, capsys):
    tmp = tmp_path_factory.mktemp("onnx")
    masks = synthetic_video.truth[:16]
    np.savez(tmp / "masks.npz", masks=masks)
    common = ["track", "--model", tiny_model, "--masks", tmp / "masks.npz", "--quiet"]
    rc, err = run_main(capsys, *common, "--out", tmp / "auto.bvh")
    assert rc == 0, err
    # given initial poses: the automatic start compares candidate scores that each side's own descriptor moves a
    # little, so a near tie may pick another start frame; the tracking itself must agree
    np.save(tmp / "init.npy", np.load(tmp / "auto.npz")["x"][:2])
    rc, err = run_main(capsys, *common, "--out", tmp / "torch.bvh", "--init", tmp / "init.npy")
    assert rc == 0, err
    rc, err = run_main(capsys, *common, "--out", tmp / "onnx.bvh", "--onnx", tiny_export, "--init", tmp / "init.npy")
    assert rc == 0, err
    a, b = np.load(tmp / "torch.npz"), np.load(tmp / "onnx.npz")
    assert int(a["start_frame"]) == int(b["start_frame"]) == 0
    # each side runs its own descriptor (float32 atan2/log can move a point pair across a bin edge, see
    # tests/deploy/test_descriptor_onnx.py), and closed-loop tracking carries such differences on
    np.testing.assert_allclose(b["x"], a["x"], rtol=1e-3, atol=0.05)
    np.testing.assert_array_equal(b["coasted"], a["coasted"])
    assert load_bvh(tmp / "onnx.bvh").num_frames == len(masks)
    not_export = tmp / "not_export"
    not_export.mkdir()
    _one_line_error(*run_main(capsys, *common, "--out", tmp / "x.bvh", "--onnx", not_export), "not_export")
    _one_line_error(*run_main(capsys, *common, "--out", tmp / "x.bvh", "--onnx", tmp / "missing"), "missing")
