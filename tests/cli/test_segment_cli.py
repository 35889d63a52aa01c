"""``torchsil segment`` (torchsil.cli.segment): naming rules, PNG format, one-line errors, no overwrite."""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import pytest

from torchsil.runtime import segment as S
from torchsil.cli import main as torchsil_main
from torchsil.cli.segment import list_frames, mask_names, register


def main(argv):
    return torchsil_main(["segment", *argv])


def run_cli(capsys, *argv) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def scene(t: int, h: int = 72, w: int = 128) -> np.ndarray:
    """A grey textured scene with a dark upright box (a 'person') that moves right by 4 px per frame."""
    rng = np.random.default_rng(0)
    f = np.clip(120 + rng.normal(0, 3, (h, w, 3)), 0, 255).astype(np.uint8)
    f[20:60, 20 + 4 * t:34 + 4 * t] = (40, 30, 150)
    return f


@pytest.fixture
def frames_dir(tmp_path) -> Path:
    d = tmp_path / "shots"
    d.mkdir()
    for t, name in enumerate(["f1.jpg", "f2.png", "f10.jpg", "f3.bmp"]):  # natural order: f1 f2 f3 f10
        cv2.imwrite(str(d / name), scene(t))
    (d / "notes.txt").write_text("not an image")
    return d


@pytest.fixture
def video(tmp_path) -> Path:
    path = tmp_path / "clip.avi"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (128, 72))
    assert wr.isOpened()
    for t in range(6):
        wr.write(scene(t))
    wr.release()
    return path


def test_register_contract():
    parser = argparse.ArgumentParser(prog="torchsil")
    sub = parser.add_subparsers(dest="command")
    register(sub)
    args = parser.parse_args(["segment", "--video", "v.mp4", "--out", "o", "--segmenter", "mog2"])
    assert args.command == "segment" and args.segmenter == "mog2" and callable(args.run)
    with pytest.raises(SystemExit):
        parser.parse_args(["segment", "--video", "v.mp4", "--frames", "d", "--out", "o"])  # exclusive
    with pytest.raises(SystemExit):
        parser.parse_args(["segment", "--video", "v.mp4", "--out", "o", "--segmenter", "grabcut"])


def test_names(frames_dir):
    files = list_frames(frames_dir)
    assert [f.name for f in files] == ["f1.jpg", "f2.png", "f3.bmp", "f10.jpg"]
    assert mask_names(files) == ["f1.png", "f2.png", "f3.png", "f10.png"]
    assert mask_names(3) == ["00000.png", "00001.png", "00002.png"]


@pytest.mark.parametrize("name", ["median", pytest.param("learned", marks=pytest.mark.skipif(
    not S.learned_available(), reason="learned segmenter models not installed"))])
def test_frames_folder(capsys, frames_dir, tmp_path, name):
    out = tmp_path / "masks"
    rc, err = run_cli(capsys, "--frames", frames_dir, "--out", out, "--segmenter", name, "--quiet")
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["f1.png", "f10.png", "f2.png", "f3.png"]
    for p in out.iterdir():
        m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        assert m.dtype == np.uint8 and m.shape == (72, 128) and set(np.unique(m)) <= {0, 255}


def test_frames_folder_matches_api(capsys, frames_dir, tmp_path):
    """The PNGs hold exactly the masks of segment_frames on the same images (mog2, all frames at once)."""
    out = tmp_path / "masks"
    assert run_cli(capsys, "--frames", frames_dir, "--out", out, "--segmenter", "mog2", "--quiet")[0] == 0
    files = list_frames(frames_dir)
    ref = S.segment_frames(np.stack([cv2.imread(str(f)) for f in files]), "mog2")
    got = np.stack([cv2.imread(str(out / n), cv2.IMREAD_GRAYSCALE) == 255 for n in mask_names(files)])
    np.testing.assert_array_equal(got, ref)


@pytest.mark.skipif(not S.learned_available(), reason="learned segmenter models not installed")
def test_frames_folder_learned_follows_person(capsys, shared_data, tmp_path):
    """--frames with the learned backend reads the images one at a time and follows the person across them: the
    PNGs equal segment_frames on the stacked images (which tracks too), and the person is found in each."""
    from segment_helpers import load_clip

    frames = load_clip(shared_data)[0][:6]
    shots = tmp_path / "shots"
    shots.mkdir()
    for t, f in enumerate(frames):
        cv2.imwrite(str(shots / f"{t:03d}.png"), f)  # lossless: the CLI sees the same pixels
    out = tmp_path / "masks"
    rc, err = run_cli(capsys, "--frames", shots, "--out", out, "--quiet")
    assert rc == 0, err
    got = np.stack([cv2.imread(str(out / f"{t:03d}.png"), cv2.IMREAD_GRAYSCALE) == 255 for t in range(6)])
    np.testing.assert_array_equal(got, S.segment_frames(frames, "learned"))
    assert got.reshape(6, -1).sum(1).min() > 5000


def test_video(capsys, video, tmp_path):
    out = tmp_path / "a" / "b"  # created with its parents
    rc, err = run_cli(capsys, "--video", video, "--out", out, "--segmenter", "median", "--max-frames", "5")
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == [f"{t:05d}.png" for t in range(5)]
    assert "5 masks (median)" in err


def test_errors(capsys, tmp_path, frames_dir, video):
    def fails(*argv, match: str) -> None:
        rc, err = run_cli(capsys, *argv)
        assert rc == 2, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("torchsil segment: error:") and match in lines[0], err

    out = tmp_path / "out"
    fails("--video", tmp_path / "missing.mp4", "--out", out, match="does not exist")
    junk = tmp_path / "junk.avi"
    junk.write_text("not a video")
    fails("--video", junk, "--out", out, "--segmenter", "median", match="cannot be opened")
    afile = tmp_path / "afile"
    afile.write_text("x")
    fails("--video", video, "--out", afile, match="exists and is not a folder")
    fails("--frames", tmp_path / "nowhere", "--out", out, match="does not exist")
    fails("--frames", afile, "--out", out, match="is not a folder")
    empty = tmp_path / "empty"
    empty.mkdir()
    fails("--frames", empty, "--out", out, match="holds no image")
    fails("--frames", frames_dir, "--out", out, "--max-frames", "0", match="--max-frames must be at least 1")
    fails("--video", video, "--out", out, "--threads", "0", match="--threads must be at least 1")
    clash = tmp_path / "clash"
    clash.mkdir()
    cv2.imwrite(str(clash / "a.jpg"), scene(0))
    cv2.imwrite(str(clash / "a.png"), scene(1))
    fails("--frames", clash, "--out", out, match="would both write mask 'a.png'")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "x.png").write_bytes(b"not a png")
    fails("--frames", broken, "--out", out, "--segmenter", "median", match="cannot be read as an image")
    sizes = tmp_path / "sizes"
    sizes.mkdir()
    cv2.imwrite(str(sizes / "1.png"), scene(0))
    cv2.imwrite(str(sizes / "2.png"), scene(0, 80, 128))
    fails("--frames", sizes, "--out", out, "--segmenter", "mog2", match="differ in size")


def test_never_overwrites_input(capsys, frames_dir):
    before = {p.name: p.read_bytes() for p in frames_dir.iterdir()}
    rc, err = run_cli(capsys, "--frames", frames_dir, "--out", frames_dir, "--segmenter", "median")
    assert rc == 2 and "would overwrite input image 'f2.png'" in err
    assert {p.name: p.read_bytes() for p in frames_dir.iterdir()} == before  # nothing written


def test_out_beside_jpgs_is_fine(capsys, tmp_path):
    """Masks may go into the input folder when no input is a PNG of a mask's name (f.jpg → f.png)."""
    d = tmp_path / "jpgs"
    d.mkdir()
    for t in range(3):
        cv2.imwrite(str(d / f"{t:03d}.jpg"), scene(t))
    rc, err = run_cli(capsys, "--frames", d, "--out", d, "--segmenter", "median", "--quiet")
    assert rc == 0, err
    assert sorted(p.name for p in d.iterdir()) == ["000.jpg", "000.png", "001.jpg", "001.png", "002.jpg", "002.png"]
