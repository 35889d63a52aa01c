"""`torchsil track | export | train`: nothing lost (outputs never overwrite inputs), nothing late (every check before
the first expensive stage), one-line errors; and `track --onnx` on a Python where torch cannot be imported."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli_helpers import one_line_error
from synthetic_video import SyntheticVideo
from torchsil.cli import main
from torchsil.mocap.bvh import load_bvh
from torchsil.runtime.atomic import TEMP_MARK

REPO = Path(__file__).resolve().parents[2]
N_FRAMES = 14

# runs `python -m torchsil ...` with torch and kornia unimportable (as on the deployment install)
NO_TORCH = ("import runpy, sys; sys.modules['torch'] = None; sys.modules['kornia'] = None; "
            "sys.argv = ['torchsil'] + sys.argv[1:]; runpy.run_module('torchsil', run_name='__main__')")


def run_main(capsys, *argv) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


@pytest.fixture(scope="module")
def masks_npz(synthetic_video: SyntheticVideo, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("safety_masks") / "masks.npz"
    np.savez_compressed(path, masks=synthetic_video.truth[:N_FRAMES])
    return path


def test_track_onnx_without_torch(tiny_model, tiny_export, masks_npz, synthetic_video, tmp_path, capsys):
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"}
    out = tmp_path / "free.bvh"
    res = subprocess.run([sys.executable, "-c", NO_TORCH, "track", "--onnx", str(tiny_export), "--masks",
                          str(masks_npz), "--out", str(out), "--quiet"], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    # the same export driven with the model present (torch decoder, torch BVH shell): the same tracking
    rc, err = run_main(capsys, "track", "--model", tiny_model, "--onnx", tiny_export, "--masks", masks_npz,
                       "--out", tmp_path / "with_torch.bvh", "--quiet")
    assert rc == 0, err
    a, b = np.load(out.with_suffix(".npz")), np.load(tmp_path / "with_torch.npz")
    np.testing.assert_array_equal(a["x"], b["x"])
    np.testing.assert_array_equal(a["coasted"], b["coasted"])
    assert list(a["x_names"]) == list(b["x_names"])
    free, ref = load_bvh(out), load_bvh(tmp_path / "with_torch.bvh")
    assert free.skeleton.joint_names == ref.skeleton.joint_names and free.num_frames == N_FRAMES
    np.testing.assert_allclose(free.euler_deg.numpy(), ref.euler_deg.numpy(), atol=2e-6)
    assert free.frame_time == ref.frame_time
    # a video in: segmentation is torch-free too (median: the learned segmenter sees no person in the capsule figure)
    res = subprocess.run([sys.executable, "-c", NO_TORCH, "track", "--onnx", str(tiny_export), "--video",
                          str(synthetic_video.path), "--max-frames", str(N_FRAMES), "--out", str(tmp_path / "v.bvh"),
                          "--segmenter", "median", "--quiet"], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert load_bvh(tmp_path / "v.bvh").num_frames == N_FRAMES
    # with torch blocked, what needs torch fails on one line instead of a traceback
    res = subprocess.run([sys.executable, "-c", NO_TORCH, "track", "--model", str(tiny_model), "--masks",
                          str(masks_npz), "--out", str(tmp_path / "x.bvh"), "--quiet"], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=120)
    one_line_error(res.returncode, res.stderr, "track", "needs torch")


def test_outputs_never_overwrite_inputs(tiny_model, masks_npz, synthetic_video, tmp_path, capsys):
    masks = tmp_path / "walk.npz"
    shutil.copy(masks_npz, masks)
    before = masks.read_bytes()
    one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--masks", masks, "--out", tmp_path / "walk.bvh",
                             "--quiet"), "track", "--out", "--masks", "walk.npz")
    assert masks.read_bytes() == before and not (tmp_path / "walk.bvh").exists()
    video = tmp_path / "clip.avi"
    shutil.copy(synthetic_video.path, video)
    one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", video, "--out", tmp_path / "o.bvh",
                             "--overlay", tmp_path / "." / "clip.avi", "--quiet"), "track", "--overlay", "--video")
    folder = tmp_path / "pngs"
    folder.mkdir()
    for t in range(3):
        cv2.imwrite(str(folder / f"m{t}.png"), synthetic_video.truth[t].astype(np.uint8) * 255)
    (folder / "run.csv").write_text("keep me")
    one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--masks", folder, "--out", folder / "run.bvh",
                             "--quiet"), "track", "--out", "--masks", "run.csv")
    assert (folder / "run.csv").read_text() == "keep me"
    os.link(masks, tmp_path / "hard.npz")  # a hard link is the same file under another name
    one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--masks", masks, "--out", tmp_path / "hard.bvh",
                             "--quiet"), "track", "hard.npz")


def test_track_checks_before_work(tiny_model, tiny_export, masks_npz, tmp_path, capsys):
    common = ["track", "--model", tiny_model, "--masks", masks_npz, "--quiet"]
    out = tmp_path / "o.bvh"
    one_line_error(*run_main(capsys, "track", "--model", tmp_path, "--masks", masks_npz, "--out", out, "--quiet"),
                   "track", "is a directory")
    (tmp_path / "afile").write_text("x")
    one_line_error(*run_main(capsys, *common, "--out", tmp_path / "afile" / "o.bvh"), "track", "is a file")
    (tmp_path / "folder.bvh").mkdir()
    one_line_error(*run_main(capsys, *common, "--out", tmp_path / "folder.bvh"), "track", "is a directory")
    for fps in ("0.5", "5000", "nan"):
        one_line_error(*run_main(capsys, *common, "--out", out, "--fps", fps), "track", "--fps", "between")
    bad = np.zeros((2, 7))
    np.save(tmp_path / "short.npy", bad)
    one_line_error(*run_main(capsys, *common, "--out", out, "--init", tmp_path / "short.npy"), "track", "[2, ")
    x = np.load(tmp_path / "short.npy")
    from torchsil.tracking.model_io import load_model

    m = load_model(tiny_model).pose_dim
    nan = np.full((2, m), np.nan)
    np.save(tmp_path / "nan.npy", nan)
    one_line_error(*run_main(capsys, *common, "--out", out, "--init", tmp_path / "nan.npy"), "track", "finite")
    one_line_error(*run_main(capsys, *common, "--out", out, "--device", "gpu0"), "track", "gpu0",
                   "not a torch device")
    import torch

    if not torch.cuda.is_available():
        one_line_error(*run_main(capsys, *common, "--out", out, "--device", "cuda"), "track", "no CUDA")
    one = tmp_path / "one.npz"
    np.savez(one, masks=np.load(masks_npz)["masks"][:1])
    one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--masks", one, "--out", out, "--quiet"),
                   "track", "at least 2 frames")
    one_video = tmp_path / "one.avi"
    writer = cv2.VideoWriter(str(one_video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    writer.write(np.zeros((48, 64, 3), np.uint8))
    writer.release()
    one_line_error(*run_main(capsys, "track", "--model", tiny_model, "--video", one_video, "--out", out,
                             "--quiet"), "track", "at least 2 frames")
    if os.geteuid() != 0:  # root writes into read-only folders
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            one_line_error(*run_main(capsys, *common, "--out", ro / "o.bvh"), "track", "not writable")
        finally:
            ro.chmod(0o755)
    assert not out.exists() and x.shape == (2, 7)
    assert not [p for p in tmp_path.iterdir() if TEMP_MARK in p.name]


def _broken_export(tiny_export: Path, tmp_path: Path, name: str) -> Path:
    folder = tmp_path / name
    shutil.copytree(tiny_export, folder)
    return folder


def _edit_meta(folder: Path, edit) -> None:
    meta = json.loads((folder / "meta.json").read_text())
    edit(meta)
    (folder / "meta.json").write_text(json.dumps(meta))


def test_track_onnx_folder_errors(tiny_model, tiny_export, masks_npz, tmp_path, capsys):
    out = tmp_path / "o.bvh"

    def track(folder, *extra):
        return run_main(capsys, "track", "--onnx", folder, "--masks", masks_npz, "--out", out, "--quiet", *extra)

    corrupt = _broken_export(tiny_export, tmp_path, "corrupt")
    (corrupt / "descriptor.onnx").write_bytes(b"\x00 not a protobuf" * 20)
    one_line_error(*track(corrupt), "track", "corrupt", "descriptor.onnx")
    missing_key = _broken_export(tiny_export, tmp_path, "missing_key")
    _edit_meta(missing_key, lambda m: m.pop("tracker_config"))
    one_line_error(*track(missing_key), "track", "meta.json", "tracker_config")
    wrong_dim = _broken_export(tiny_export, tmp_path, "wrong_dim")
    _edit_meta(wrong_dim, lambda m: m.update(pose_dim=m["pose_dim"] + 1))
    one_line_error(*track(wrong_dim), "track", "wrong_dim")
    wrong_type = _broken_export(tiny_export, tmp_path, "wrong_type")
    _edit_meta(wrong_type, lambda m: m.update(pose_dim="many"))
    one_line_error(*track(wrong_type), "track", "meta.json")
    mixed = _broken_export(tiny_export, tmp_path, "mixed")
    _edit_meta(mixed, lambda m: m.update(export_id="0" * 32))
    one_line_error(*track(mixed), "track", "different exports")
    no_framing = _broken_export(tiny_export, tmp_path, "no_framing")
    _edit_meta(no_framing, lambda m: (m.pop("framing"), m.pop("image_size")))
    one_line_error(*track(no_framing), "track", "framing")
    other = _broken_export(tiny_export, tmp_path, "other_model")
    _edit_meta(other, lambda m: m.update(num_relevance=m["num_relevance"] + 1))  # now caught against its own graphs
    one_line_error(*track(other, "--model", tiny_model), "track", "'num_relevance'", "graphs disagree")
    assert not out.exists()


def test_export_errors_and_swap(tiny_model, tiny_export, tmp_path, capsys):
    one_line_error(*run_main(capsys, "export", "--model", tmp_path, "--out", tmp_path / "e"), "export",
                   "is a directory")
    (tmp_path / "afile").write_text("x")
    one_line_error(*run_main(capsys, "export", "--model", tiny_model, "--out", tmp_path / "afile"), "export",
                   "is a file")
    inside = tmp_path / "run"
    inside.mkdir()
    shutil.copy(tiny_model, inside / "model.pt")
    one_line_error(*run_main(capsys, "export", "--model", inside / "model.pt", "--out", inside), "export",
                   "would overwrite")
    assert (inside / "model.pt").read_bytes() == tiny_model.read_bytes()
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "thesis.tex").write_text("years of work")
    one_line_error(*run_main(capsys, "export", "--model", tiny_model, "--out", docs), "export", "not a torchsil export")
    assert (docs / "thesis.tex").read_text() == "years of work"
    meta = json.loads((tiny_export / "meta.json").read_text())
    assert {"framing", "image_size", "export_id"} <= set(meta)
    import onnx

    for name in meta["files"].values():  # every file of the export carries the export's id
        if name.endswith(".npz"):  # the hypothesis model's examples
            assert str(np.load(tiny_export / name)["export_id"]) == meta["export_id"], name
            continue
        props = {p.key: p.value for p in onnx.load(str(tiny_export / name), load_external_data=False).metadata_props}
        assert props["export_id"] == meta["export_id"], name
    assert not [p for p in tiny_export.parent.iterdir() if TEMP_MARK in p.name]


def test_train_checks_before_work(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    walk = "humanoid3d_walk"
    one_line_error(*run_main(capsys, "train", "--device", "gpu0", "--out", tmp_path / "r"), "train", "gpu0")
    one_line_error(*run_main(capsys, "train", "--fps", "5000", "--out", tmp_path / "r"), "train", "fps")
    one_line_error(*run_main(capsys, "train", "--out", tmp_path / "afile" / "r"), "train", "is a file")
    one_line_error(*run_main(capsys, "train", "--train", tmp_path / "none.bvh", "--out", tmp_path / "r"), "train",
                   "none.bvh", "does not exist")
    (tmp_path / "dir.bvh").mkdir()
    one_line_error(*run_main(capsys, "train", "--train", tmp_path / "dir.bvh", "--out", tmp_path / "r"), "train",
                   "is a directory")
    from torchsil.mocap.bvh import save_bvh
    from torchsil.mocap.deepmimic import load_deepmimic

    text = save_bvh(load_deepmimic(walk), tmp_path / "w.bvh").read_text().splitlines()
    text = [("Frame Time: 1000000" if line.startswith("Frame Time") else line) for line in text]
    (tmp_path / "slow.bvh").write_text("\n".join(text) + "\n")
    one_line_error(*run_main(capsys, "train", "--train", walk, "--val", tmp_path / "slow.bvh", "--out",
                             tmp_path / "r"), "train", "slow.bvh", "Frame Time")
    one_line_error(*run_main(capsys, "train", "--dampings", "lots", "--out", tmp_path / "r"), "train", "dampings")
    assert not (tmp_path / "r").exists()


def test_train_without_torch_is_one_line(tmp_path):
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, "-c", NO_TORCH, "train", "--out", str(tmp_path / "r")], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=60)
    one_line_error(res.returncode, res.stderr, "train", "torchsil[train]")
