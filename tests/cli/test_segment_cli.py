"""``torchsil segment`` (torchsil.cli.segment): naming rules, PNG format, one-line errors, no overwrite."""
from __future__ import annotations

import argparse
import os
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


def test_out_holding_other_files_is_refused(capsys, tmp_path):
    """--out is replaced whole, so a folder holding anything but masks (here the input images themselves, or a
    note) is refused before any work, and left as it was."""
    d = tmp_path / "jpgs"
    d.mkdir()
    for t in range(3):
        cv2.imwrite(str(d / f"{t:03d}.jpg"), scene(t))
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    rc, err = run_cli(capsys, "--frames", d, "--out", d, "--segmenter", "median", "--quiet")
    assert rc == 2 and "would overwrite the input images" in err and len(err.strip().splitlines()) == 1
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    cv2.imwrite(str(out / "photo.png"), scene(0))  # a colour PNG: not a mask
    rc, err = run_cli(capsys, "--frames", d, "--out", out, "--segmenter", "median", "--quiet")
    assert rc == 2 and "not masks of an earlier 'torchsil segment' run" in err and "name a new or empty" in err
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "photo.png"]


def _masks(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _leftovers(folder: Path) -> list[str]:
    from torchsil.runtime.atomic import TEMP_MARK

    return [p.name for p in folder.iterdir() if TEMP_MARK in p.name]


def test_rerun_replaces_the_folder_whole(capsys, video, tmp_path):
    """A shorter rerun leaves exactly its own masks (none of the earlier run's extra ones)."""
    out = tmp_path / "masks"
    assert run_cli(capsys, "--video", video, "--out", out, "--segmenter", "median", "--quiet")[0] == 0
    assert sorted(_masks(out)) == [f"{t:05d}.png" for t in range(6)]
    rc, err = run_cli(capsys, "--video", video, "--out", out, "--segmenter", "median", "--max-frames", "3", "--quiet")
    assert rc == 0, err
    assert sorted(_masks(out)) == [f"{t:05d}.png" for t in range(3)]
    assert _leftovers(tmp_path) == []


def test_interrupted_run_leaves_previous_masks(capsys, monkeypatch, video, tmp_path):
    import torchsil.cli.segment as seg_cli

    out = tmp_path / "masks"
    assert run_cli(capsys, "--video", video, "--out", out, "--segmenter", "mog2", "--quiet")[0] == 0
    before = _masks(out)
    real, calls = seg_cli._write, []

    def interrupted(path, mask):
        calls.append(path.name)
        if len(calls) == 3:
            raise KeyboardInterrupt  # Ctrl-C after two masks of the new run
        real(path, mask)

    monkeypatch.setattr(seg_cli, "_write", interrupted)
    try:  # the CLI turns Ctrl-C into a line and a nonzero status (or lets it through: either way nothing changes)
        rc = main([str(a) for a in ("--video", video, "--out", out, "--segmenter", "median", "--quiet")])
    except KeyboardInterrupt:
        rc = 130
    assert rc != 0 and len(calls) == 3
    assert _masks(out) == before and _leftovers(tmp_path) == []


def test_unreadable_frame_fails_before_writing(capsys, monkeypatch, tmp_path):
    import torchsil.cli.segment as seg_cli

    shots = tmp_path / "shots"
    shots.mkdir()
    for t in range(30):
        cv2.imwrite(str(shots / f"{t:02d}.png"), scene(t % 8))
    out = tmp_path / "masks"
    assert run_cli(capsys, "--frames", shots, "--out", out, "--segmenter", "median", "--quiet")[0] == 0
    before = _masks(out)
    (shots / "20.png").write_text("a text file named .png")
    written = []
    monkeypatch.setattr(seg_cli, "_write", lambda path, mask: written.append(path))
    rc, err = run_cli(capsys, "--frames", shots, "--out", out, "--segmenter", "median", "--quiet")
    assert rc == 2 and "'" + str(shots / "20.png") + "' cannot be read as an image" in err
    assert len(err.strip().splitlines()) == 1 and written == []  # failed at the scan: not one mask written
    assert _masks(out) == before and _leftovers(tmp_path) == []


def test_write_error_is_one_line_and_keeps_previous_masks(capsys, monkeypatch, video, tmp_path):
    """A full disk mid-way (ENOSPC from the 3rd mask): one line, exit 2, the earlier masks as they were."""
    import errno

    import torchsil.cli.segment as seg_cli

    out = tmp_path / "masks"
    assert run_cli(capsys, "--video", video, "--out", out, "--segmenter", "median", "--quiet")[0] == 0
    before, real, calls = _masks(out), seg_cli._write, []

    def full(path, mask):
        calls.append(path)
        if len(calls) >= 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(path, mask)

    monkeypatch.setattr(seg_cli, "_write", full)
    rc, err = run_cli(capsys, "--video", video, "--out", out, "--segmenter", "mog2", "--quiet")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "No space left on device" in err
    assert _masks(out) == before and _leftovers(tmp_path) == []


def test_a_second_run_onto_the_same_out_is_refused(capsys, video, tmp_path):
    """--out is locked for the run (torchsil.runtime.atomic.output_lock): while another run holds it, segment is
    refused in one line and the folder is left as it was."""
    from torchsil.runtime.atomic import output_lock

    out = tmp_path / "masks"
    assert torchsil_main(["segment", "--video", str(video), "--segmenter", "median", "--out", str(out),
                          "--quiet"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    with output_lock([out]):
        rc = torchsil_main(["segment", "--video", str(video), "--segmenter", "median", "--out", str(out),
                            "--max-frames", "3", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "being written by another torchsil run" in err and len(err.strip().splitlines()) == 1, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
