"""Streaming input (issue 27): the streamed path equals the whole-clip path bit for bit, and holds no clip in memory.

Each segmenter's :meth:`~torchsil.runtime.segment.Segmenter.stream_masks` over a re-decoded
:class:`~torchsil.runtime.video.VideoClip` (and over a :class:`~torchsil.cli.segment.FrameFolder`) against its
``segment`` of the decoded clip; ``track``'s input stage (:func:`torchsil.cli.track_input.load_input`) against the
framing of the whole clip's masks; the sizes of what that stage keeps.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from torchsil.cli._common import CLIError
from torchsil.cli.segment import FrameFolder, SegmentCLIError, scan_frames
from torchsil.cli.track_input import PackedMasks, frames_again, load_input
from torchsil.runtime import segment as S
from torchsil.runtime import video as V
from torchsil.runtime.framing import Framing

H, W, T = 96, 160, 40
FRAMING = Framing(fill=0.75, centre_u=0.5, centre_v=0.52, size=64)


def scene(t: int) -> np.ndarray:
    """A textured scene with a dark upright 'person' (a box with a head) walking right; absent in frame 7."""
    rng = np.random.default_rng(0)
    f = cv2.GaussianBlur(rng.integers(60, 200, (H, W, 3)).astype(np.uint8), (0, 0), 2)
    f = np.clip(f.astype(np.int16) + np.random.default_rng(t).integers(-3, 4, f.shape), 0, 255).astype(np.uint8)
    if t != 7:
        x = 10 + 3 * t
        f[30:80, x:x + 14] = (40, 30, 150)
        cv2.circle(f, (x + 7, 23), 6, (40, 30, 150), -1)
    return f


@pytest.fixture(scope="module")
def clip_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("stream") / "walk.avi"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 12.0, (W, H))
    assert wr.isOpened()
    for t in range(T):
        wr.write(scene(t))
    wr.release()
    return path


@pytest.fixture(scope="module")
def shots(clip_path) -> list[Path]:
    """The decoded clip as lossless PNGs (the same pixels as the video's frames)."""
    folder = clip_path.parent / "shots"
    folder.mkdir()
    for t, f in enumerate(V.read_video(clip_path)[0]):
        cv2.imwrite(str(folder / f"{t}.png"), f)
    return [folder / f"{t}.png" for t in range(T)]


@pytest.mark.parametrize("name", ["median", "mog2"])
def test_stream_masks_equal_whole_clip(clip_path, shots, name):
    frames = V.read_video(clip_path)[0]
    whole = S.make_segmenter(name).segment(frames)
    assert whole.reshape(T, -1).any(axis=1).sum() >= T - 4  # the person is found: the test compares real masks
    streamed = np.stack(list(S.make_segmenter(name).stream_masks(V.VideoClip(clip_path))))
    np.testing.assert_array_equal(streamed, whole)
    folder = np.stack(list(S.make_segmenter(name).stream_masks(FrameFolder(shots))))
    np.testing.assert_array_equal(folder, whole)
    listed = np.stack(list(S.make_segmenter(name).stream_masks(list(frames))))  # any re-iterable clip
    np.testing.assert_array_equal(listed, whole)


@pytest.mark.skipif(not S.learned_available(), reason="learned segmenter models not installed")
def test_learned_stream_masks_equal_whole_clip(shared_data):
    """The learned segmenter on 6 frames of the real clip (it finds people, not boxes): one pass, following the
    person from frame to frame, as its whole-clip ``segment``."""
    path = shared_data / "video" / "real_outdoor_waving.avi"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    frames = V.read_video(path, 6, max_height=240)[0]
    whole = S.make_segmenter("learned").segment(frames)
    assert whole.reshape(6, -1).any(axis=1).all()
    streamed = S.make_segmenter("learned").stream_masks(V.iter_video(path, 6, max_height=240))  # one pass is enough
    np.testing.assert_array_equal(np.stack(list(streamed)), whole)


def test_background_stream_needs_a_reiterable_clip(clip_path):
    with pytest.raises(TypeError, match="'clip'.*re-iterable"):
        S.make_segmenter("median").stream_masks(iter(V.VideoClip(clip_path, 3)))
    frames = V.read_video(clip_path, 3)[0]
    odd = [frames[0], frames[1][:90]]
    with pytest.raises(ValueError, match="one size.*frame 1"):
        list(S.make_segmenter("mog2").stream_masks(odd))


@pytest.mark.parametrize("name", ["median", "mog2"])
def test_track_input_equals_whole_clip_framing(clip_path, shots, name):
    frames = V.read_video(clip_path)[0]
    masks = S.make_segmenter(name).segment(frames)
    found = masks.reshape(T, -1).any(axis=1)
    for kwargs in ({"video": clip_path, "masks": None}, {"video": None, "masks": None, "frames": shots[0].parent}):
        inp = load_input(**kwargs, framing=FRAMING, segmenter=name, keep_masks=True)
        np.testing.assert_array_equal(inp.found, found)
        np.testing.assert_array_equal(inp.norm, FRAMING.normalise(masks, found))
        np.testing.assert_array_equal(inp.transforms, FRAMING.transforms(masks, found))
        np.testing.assert_array_equal(np.stack(list(inp.masks)), masks)
        np.testing.assert_array_equal(np.stack(list(frames_again(inp))), frames)  # the overlay's second pass
    assert inp.fps == 30.0 and load_input(clip_path, None, framing=FRAMING, segmenter=name).fps == 12.0


def test_track_input_holds_no_frames(clip_path):
    """The input stage keeps O(S²) a frame (the framed silhouettes), never a [T, H, W, 3] clip or [T, H, W] masks."""
    inp = load_input(clip_path, None, framing=FRAMING, segmenter="median")
    assert len(inp) == T and inp.masks is None and inp.frame_size == (H, W)
    arrays = {k: v for k, v in vars(inp).items() if isinstance(v, np.ndarray)}
    assert set(arrays) == {"norm", "transforms", "found", "full_frame"}
    assert all(a.ndim <= 3 and a.shape[0] == T for a in arrays.values())
    assert inp.norm.shape == (T, FRAMING.size, FRAMING.size)
    assert inp.nbytes <= T * (FRAMING.size ** 2 + 64)  # bool silhouettes + a transform and two flags a frame
    assert isinstance(inp.clip, V.VideoClip)  # the overlay re-decodes: the clip object holds no frame
    assert not any(isinstance(v, np.ndarray) for v in vars(inp.clip).values())
    kept = load_input(clip_path, None, framing=FRAMING, segmenter="median", keep_masks=True)
    assert kept.masks.nbytes < T * H * W / 8 / 4  # packed bounding boxes: far below even one bit a pixel


def test_packed_masks_round_trip():
    rng = np.random.default_rng(3)
    masks = rng.random((6, 17, 23)) > 0.7
    masks[2] = False
    masks[4, 3:5, 20:23] = True
    pm = PackedMasks((17, 23))
    for m in masks:
        pm.append(m)
    assert pm.shape == masks.shape and len(pm) == 6
    np.testing.assert_array_equal(np.stack(list(pm)), masks)
    with pytest.raises(ValueError, match="'mask'"):
        pm.append(np.zeros((3, 3), bool))


def test_mask_input_streams(tmp_path):
    rng = np.random.default_rng(5)
    masks = np.zeros((9, H, W), bool)
    for t in range(9):
        masks[t, 20:70, 30 + 5 * t:45 + 5 * t] = rng.random((50, 15)) > 0.1
    folder = tmp_path / "m"
    folder.mkdir()
    for t, m in enumerate(masks):
        cv2.imwrite(str(folder / f"{t}.png"), m.astype(np.uint8) * 255)
    np.testing.assert_array_equal(np.stack(list(V.iter_masks(folder))), masks)
    inp = load_input(None, folder, framing=FRAMING, max_frames=7, keep_masks=True)
    found = masks[:7].reshape(7, -1).any(axis=1)
    np.testing.assert_array_equal(inp.norm, FRAMING.normalise(masks[:7], found))
    assert inp.clip is None and list(frames_again(inp)) == [None] * 7


def test_unreadable_frame_fails_up_front(shots, tmp_path):
    folder = tmp_path / "bad"
    folder.mkdir()
    for p in shots[:5]:
        (folder / p.name).write_bytes(p.read_bytes())
    (folder / "3.png").write_text("not an image")
    with pytest.raises(SegmentCLIError, match="'.*3.png' cannot be read as an image"):
        scan_frames(sorted(folder.iterdir()))
    with pytest.raises(CLIError, match="3.png"):
        load_input(None, None, frames=folder, framing=FRAMING, segmenter="median")


def test_track_frames_scans_before_loading_the_model(shots, tmp_path, capsys):
    """`track --frames` with a text file named .png fails at the path checks, naming it: before the model is read
    (here --model is not even a model) and before any frame is segmented."""
    from torchsil.cli import main

    folder = tmp_path / "bad"
    folder.mkdir()
    for p in shots[:4]:
        (folder / p.name).write_bytes(p.read_bytes())
    (folder / "2.png").write_text("not an image")
    fake = tmp_path / "model.pt"
    fake.write_bytes(b"not read")
    rc = main(["track", "--model", str(fake), "--frames", str(folder), "--out", str(tmp_path / "o.bvh"),
               "--segmenter", "median", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and f"'{folder / '2.png'}' cannot be read as an image" in err
    assert not (tmp_path / "o.bvh").exists()
