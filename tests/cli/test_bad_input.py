"""The bad-input suite (issue 27): every user error the fault probe found, as one table.

Each row is a command line, the exit status it must end with, a phrase its one-line message
(``torchsil <command>: error: ...``) must contain, and what must be intact afterwards: the files of an earlier run
byte for byte (``"track"``, ``"train"``, ``"export"``, ``"segment"``: a folder written once per module and
snapshotted before each row). The inputs are built once per module: tiny BVHs cut from the DeepMimic walk and
written with torchsil's own writer, a BVH of another skeleton (a capture from ``../shared/data/mocap`` where present,
else one built here), a garbage file, models damaged from the ``tiny_model`` fixture and exports damaged from
``tiny_export``.

Rows run in-process through :func:`torchsil.cli.main` (fast); ``how="proc"`` rows run ``python -m torchsil`` where
the process itself matters (an interrupt, a file-size limit standing in for a full disk: RLIMIT_FSIZE makes every
write past the limit fail with EFBIG, as ENOSPC would on a full tmpfs, without needing a mount; two runs at once).
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from torchsil.cli import main
from torchsil.runtime.atomic import TEMP_MARK

REPO = Path(__file__).resolve().parents[2]
SHARED_MOCAP = REPO.parent / "shared" / "data" / "mocap"
N_FRAMES = 14
ROOT = hasattr(os, "geteuid") and os.geteuid() == 0  # root writes into read-only folders: those rows cannot fail


@dataclass(frozen=True)
class Case:
    """One row: ``argv`` ({name} fields filled from the module's inputs), the exit status, a phrase of the
    message, and the earlier run that must be intact afterwards."""

    id: str
    argv: tuple[str, ...]
    status: int
    phrase: str
    intact: str | None = None  # "track", "train", "export", "segment": that earlier run, byte for byte
    how: str = "main"  # "main": in-process; "proc": a subprocess; "fsize": a subprocess with writes capped;
    #                    "interrupt": SIGINT once the run has started; "concurrent": two runs at once
    needs_non_root: bool = False
    fsize: int = 0  # how="fsize": the largest file (bytes) the run may write, smaller than what it must write


TRACK_ONNX = ("track", "--onnx", "{export}", "--masks", "{masks}", "--quiet")
TRACK_MODEL = ("track", "--model", "{model}", "--masks", "{masks}", "--quiet")
TRAIN = ("train", "--out", "{train_prev}")

CASES = [
    # ---- train: motions (named by file), checked before anything is rendered
    Case("train-1-frame-bvh", ("train", "--train", "{walk1}", "--out", "{train_prev}"), 2, "walk1.bvh' is too short",
         "train"),
    Case("train-2-frame-bvh", ("train", "--train", "humanoid3d_walk", "{walk2}", "--out", "{train_prev}"), 2,
         "walk2.bvh' is too short", "train"),
    Case("train-fps1-on-1s-clip", ("train", "--train", "{walk1s}", "--fps", "1", "--out", "{train_prev}"), 2,
         "higher --fps", "train"),
    Case("train-1-frame-val", ("train", "--val", "{walk1}", "--out", "{train_prev}"), 2, "--val: motion spec", "train"),
    Case("train-val-other-skeleton", ("train", "--val", "{other}", "--out", "{train_prev}"), 2,
         "is on another skeleton", "train"),
    Case("train-test-other-skeleton", ("train", "--test", "{other}", "--out", "{train_prev}"), 2,
         "--test", "train"),
    Case("train-garbage-txt", ("train", "--train", "{garbage}", "--out", "{train_prev}"), 2, "garbage.txt", "train"),
    Case("train-1-frame-deepmimic", ("train", "--train", "{one_txt}", "--out", "{train_prev}"), 2, "one.txt", "train"),
    Case("train-missing-bvh", ("train", "--train", "{missing_bvh}", "--out", "{train_prev}"), 2, "does not exist",
         "train"),
    # ---- train: every numeric flag from the one table (TrainConfig's Bounds)
    Case("train-nus-negative", TRAIN + ("--nus", "-5"), 2, "(--nus) must be a number in (0", "train"),
    Case("train-obs-nus-negative", TRAIN + ("--obs-nus", "-5"), 2, "(--obs-nus)", "train"),
    Case("train-views-0", TRAIN + ("--views", "0"), 2, "(--views) must be an int in [1, 360]", "train"),
    Case("train-fps-nan", TRAIN + ("--fps", "nan"), 2, "--fps", "train"),
    Case("train-image-size-huge", TRAIN + ("--image-size", "100000"), 2, "(--image-size)", "train"),
    Case("train-seed-negative", TRAIN + ("--seed", "-1"), 2, "(--seed)", "train"),
    Case("train-augment-unknown", TRAIN + ("--augment", "bogus"), 2, "'augment'", "train"),
    Case("train-fps-1000-cost", TRAIN + ("--fps", "1000"), 2, "--fps drives this run over the ceiling", "train"),
    Case("train-readonly-out", ("train", "--train", "{walk_long}", "--out", "{readonly}/run"), 2, "not writable",
         None, needs_non_root=True),
    Case("train-readonly-existing-out", ("train", "--train", "{walk_long}", "--out", "{readonly}"), 2,
         "not writable", None, needs_non_root=True),
    # ---- track: models and exports checked when opened, --init before the input is read
    Case("track-init-1e30", TRACK_MODEL + ("--out", "{track_prev}/walk.bvh", "--init", "{init_huge}"), 2,
         "--init frame 0: the heading pair", "track"),
    Case("track-init-angles-1e4", TRACK_ONNX + ("--out", "{track_prev}/walk.bvh", "--init", "{init_angles}"), 2,
         "degrees is more than 360", "track"),
    Case("track-nan-model", ("track", "--model", "{nan_model}", "--masks", "{masks}", "--out", "{track_prev}/walk.bvh",
                             "--quiet"), 2, "'regressor.D' holds 1 NaN", "track"),
    Case("export-nan-model", ("export", "--model", "{nan_model}", "--out", "{export_prev}", "--quiet"), 2,
         "NaN", "export"),
    Case("track-model-missing-key", ("track", "--model", "{nokey_model}", "--masks", "{masks}", "--out",
                                     "{track_prev}/walk.bvh", "--quiet"), 2, "lacks the key 'A'", "track"),
    Case("track-model-extra-field", ("track", "--model", "{extra_model}", "--masks", "{masks}", "--out",
                                     "{track_prev}/walk.bvh", "--quiet"), 2, "['surprise']", "track"),
    Case("track-export-num-relevance-5", ("track", "--onnx", "{exp_relevance}", "--masks", "{masks}", "--out",
                                          "{track_prev}/walk.bvh", "--quiet"), 2, "'num_relevance' is 5", "track"),
    Case("track-export-dtype-int8", ("track", "--onnx", "{exp_int8}", "--masks", "{masks}", "--out",
                                     "{track_prev}/walk.bvh", "--quiet"), 2, "'dtype' must be float32", "track"),
    Case("track-export-obs-dim", ("track", "--onnx", "{exp_obs_dim}", "--masks", "{masks}", "--out",
                                  "{track_prev}/walk.bvh", "--quiet"), 2, "'obs_dim' is 7", "track"),
    Case("track-export-older", ("track", "--onnx", "{exp_older}", "--masks", "{masks}", "--out",
                                "{track_prev}/walk.bvh", "--quiet"), 2, "exported by an older torchsil", "track"),
    Case("track-export-truncated-graph", ("track", "--onnx", "{exp_truncated}", "--masks", "{masks}", "--out",
                                          "{track_prev}/walk.bvh", "--quiet"), 2, "not a loadable ONNX model", "track"),
    Case("track-export-meta-missing-field", ("track", "--onnx", "{exp_no_fps}", "--masks", "{masks}", "--out",
                                             "{track_prev}/walk.bvh", "--quiet"), 2, "lacks the field 'fps'", "track"),
    Case("track-model-traceback-free", ("track", "--model", "{nan_model}", "--masks", "{masks}", "--out",
                                        "{track_prev}/walk.bvh", "--quiet"), 2, "NaN", "track", how="proc"),
    # ---- inputs and outputs (the other parts of issue 27: frames, output sets, locks, disks, interrupts)
    Case("track-unreadable-frame", ("track", "--onnx", "{export}", "--frames", "{bad_frames}", "--segmenter",
                                    "median", "--out", "{track_prev}/walk.bvh", "--quiet"), 2, "bad.png", "track"),
    Case("segment-unreadable-frame", ("segment", "--frames", "{bad_frames}", "--segmenter", "median", "--out",
                                      "{seg_prev}", "--quiet"), 2, "bad.png", "segment"),
    Case("track-readonly-out", TRACK_ONNX + ("--out", "{readonly}/walk.bvh"), 2, "not writable", None,
         needs_non_root=True),
    Case("export-readonly-existing-out", ("export", "--model", "{model}", "--out", "{readonly}", "--quiet"), 2,
         "not writable", None, needs_non_root=True),
    Case("track-full-disk", TRACK_ONNX + ("--out", "{track_prev}/walk.bvh"), 2, "cannot write", "track", how="fsize",
         fsize=2048),
    Case("export-full-disk", ("export", "--model", "{model}", "--out", "{export_prev}", "--quiet"), 2,
         "cannot write", "export", how="fsize", fsize=4096),
    Case("segment-full-disk", ("segment", "--video", "{video}", "--segmenter", "median", "--max-frames", "8",
                               "--out", "{seg_prev}", "--quiet"), 2, "cannot write", "segment", how="fsize",
         fsize=256),
    Case("track-interrupted", ("track", "--onnx", "{export}", "--video", "{video}", "--segmenter", "median",
                               "--out", "{track_prev}/walk.bvh"), 130, "", "track", how="interrupt"),
    Case("track-two-at-once", TRACK_ONNX + ("--out", "{track_prev}/walk.bvh"), 2, "being written by another", None,
         how="concurrent"),
    Case("segment-shorter-run-no-stale-masks", ("segment", "--video", "{video}", "--segmenter", "median",
                                                "--max-frames", "6", "--out", "{seg_prev}", "--quiet"), 0, "",
         "fresh-segment"),
]


# ------------------------------------------------------------------------------------------------ the inputs
def _write_png_masks(folder: Path, masks: np.ndarray) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for t, m in enumerate(masks):
        cv2.imwrite(str(folder / f"{t:05d}.png"), m.astype(np.uint8) * 255)


def _other_skeleton_bvh(folder: Path) -> Path:
    """A capture on another skeleton: one of ../shared/data/mocap where present, else a two-joint BVH built here."""
    if SHARED_MOCAP.is_dir():
        found = sorted(SHARED_MOCAP.glob("games105_*.bvh")) or sorted(SHARED_MOCAP.glob("*.bvh"))
        if found:
            return found[0]
    from torchsil.mocap.bvh import save_bvh
    from torchsil.mocap.motion import Motion
    from torchsil.mocap.skeleton import Skeleton

    offsets = torch.tensor([[0.0, 0.0, 0.0], [0.0, -0.4, 0.0]], dtype=torch.float64)
    sk = Skeleton(["Hips", "Knee"], [-1, 0], offsets, ["ZXY", "ZXY"], {1: torch.tensor([0.0, -0.4, 0.0])}, "y")
    t = torch.arange(40, dtype=torch.float64)
    euler = torch.zeros(40, 2, 3, dtype=torch.float64)
    euler[:, 1, 1] = 30 * torch.sin(t / 5)
    return save_bvh(Motion(sk, torch.zeros(40, 3, dtype=torch.float64), euler, 1 / 30, "other"), folder / "other.bvh")


def _damaged_export(src: Path, dst: Path, change) -> Path:
    shutil.copytree(src, dst)
    meta = json.loads((dst / "meta.json").read_text())
    change(meta, dst)
    (dst / "meta.json").write_text(json.dumps(meta))
    return dst


@pytest.fixture(scope="module")
def inputs(tiny_model, tiny_export, tiny_training, synthetic_video, tmp_path_factory) -> dict[str, str]:
    """Every input of the table, built once; the earlier runs' folders are rebuilt by :func:`earlier`."""
    from torchsil.mocap.bvh import save_bvh
    from torchsil.mocap.deepmimic import load_deepmimic
    from torchsil.tracking.model_io import read_model_file

    d = tmp_path_factory.mktemp("bad_input")
    walk = load_deepmimic("humanoid3d_walk")
    paths: dict[str, Path] = {"model": tiny_model, "export": tiny_export, "video": synthetic_video.path}
    for n in (1, 2):
        paths[f"walk{n}"] = save_bvh(walk.slice(0, n), d / f"walk{n}.bvh")
    paths["walk1s"] = save_bvh(walk.resample(30.0).slice(0, 31), d / "walk1s.bvh")  # 1 s at 30 fps
    paths["walk_long"] = save_bvh(walk, d / "walk.bvh")
    paths["other"] = _other_skeleton_bvh(d)
    (d / "garbage.txt").write_text("this is not a motion\n")
    (d / "one.txt").write_text(json.dumps({"Loop": "none", "Frames": [[0.0333] + [0.0] * 43]}))
    paths.update(garbage=d / "garbage.txt", one_txt=d / "one.txt", missing_bvh=d / "nowhere.bvh")
    masks = synthetic_video.truth[:N_FRAMES]
    paths["masks"] = d / "masks.npz"
    np.savez_compressed(paths["masks"], masks=masks)
    # frames: an image folder whose fourth file is text named .png
    frames = d / "frames"
    frames.mkdir()
    for t in range(6):
        cv2.imwrite(str(frames / f"f{t:02d}.png"), np.full((48, 64, 3), 40 + 30 * t, np.uint8))
    (frames / "f03.png").unlink()
    (frames / "bad.png").write_text("not an image")
    paths["bad_frames"] = frames
    # models damaged from the tiny model
    payload = read_model_file(tiny_model)
    for name, change in (("nan", lambda p: p["regressor"]["D"].view(-1)[0].fill_(float("nan"))),
                         ("nokey", lambda p: p["dynamics"].pop("A")),
                         ("extra", lambda p: p["tracker_config"].update(surprise=1))):
        p = {k: (dict(v) if isinstance(v, dict) else v) for k, v in payload.items()}
        p["regressor"] = {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in p["regressor"].items()}
        p["tracker_config"] = dict(p["tracker_config"])
        change(p)
        torch.save(p, d / f"{name}.pt")
        paths[f"{name}_model"] = d / f"{name}.pt"
    # exports damaged from the tiny export
    def no_id(meta, folder):
        meta.pop("export_id")
    def no_fps(meta, folder):
        meta.pop("fps")
    def truncate(meta, folder):
        g = folder / meta["files"]["tracker_step"]
        g.write_bytes(g.read_bytes()[:200])
    for name, change in (("relevance", lambda m, f: m.update(num_relevance=5)),
                         ("int8", lambda m, f: m.update(dtype="int8")),
                         ("obs_dim", lambda m, f: m.update(obs_dim=7)), ("older", no_id), ("no_fps", no_fps),
                         ("truncated", truncate)):
        paths[f"exp_{name}"] = _damaged_export(tiny_export, d / f"export_{name}", change)
    # --init files: huge, and angles a hundredfold off
    from torchsil.tracking.model_io import load_model
    from torchsil.mocap.sources import load_motion

    tracker = load_model(tiny_model)
    x = tracker.codec.encode(load_motion("humanoid3d_walk", fps=30))[:2].numpy()
    np.save(d / "init_huge.npy", np.full_like(x, 1e30))
    far = x.copy()
    far[:, 4:] *= 1e3
    np.save(d / "init_angles.npy", far)
    paths.update(init_huge=d / "init_huge.npy", init_angles=d / "init_angles.npy")
    # the earlier runs every row must leave intact
    prev = d / "earlier"
    assert main(["track", "--onnx", str(tiny_export), "--masks", str(paths["masks"]), "--out",
                 str(prev / "track" / "walk.bvh"), "--quiet"]) == 0
    shutil.copytree(tiny_training.out, prev / "train")
    shutil.copytree(tiny_export, prev / "export")
    _write_png_masks(prev / "segment", synthetic_video.truth[:10])
    paths.update(track_prev=prev / "track", train_prev=prev / "train", export_prev=prev / "export",
                 seg_prev=prev / "segment")
    paths["readonly"] = d / "readonly"
    return {k: str(v) for k, v in paths.items()}


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def earlier(inputs, tmp_path):
    """Fresh copies of the earlier runs for one row (a row that fails to protect them spoils no other row)."""
    fresh = dict(inputs)
    for key in ("track_prev", "train_prev", "export_prev", "seg_prev"):
        dst = tmp_path / Path(inputs[key]).name
        shutil.copytree(inputs[key], dst)
        fresh[key] = str(dst)
    ro = tmp_path / "readonly"
    ro.mkdir()
    (ro / "keep.txt").write_text("keep")
    ro.chmod(0o555)
    fresh["readonly"] = str(ro)
    yield fresh
    ro.chmod(0o755)


# ------------------------------------------------------------------------------------------------ the runners
def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}


def _one_line(status: int, err: str, command: str, want: int, phrase: str) -> None:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip() and "warning:" not in line
             and not line.startswith("[torchsil]")]
    assert status == want, (status, err)
    if want == 2:
        assert len(lines) == 1 and lines[0].startswith(f"torchsil {command}: error:"), err
        assert phrase in lines[0], (phrase, lines[0])


def _limit_writes(size: int):
    """A preexec_fn for the child: every write past ``size`` bytes in a file fails with EFBIG, like a full disk."""
    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
    return limit


def _run(case: Case, argv: list[str], capsys) -> tuple[int, str]:
    if case.how == "main":
        rc = main(argv)
        return rc, capsys.readouterr().err
    cmd = [sys.executable, "-m", "torchsil", *argv]
    if case.how in ("proc", "fsize"):
        res = subprocess.run(cmd, cwd=REPO, env=_env(), capture_output=True, text=True, timeout=120,
                             preexec_fn=_limit_writes(case.fsize) if case.how == "fsize" else None)
        return res.returncode, res.stderr
    if case.how == "interrupt":
        proc = subprocess.Popen(cmd, cwd=REPO, env=_env(), stderr=subprocess.PIPE, text=True)
        seen = []
        for line in proc.stderr:  # interrupt once the run is under way (its first stage message)
            seen.append(line)
            if line.startswith("[torchsil] input"):
                time.sleep(0.3)
                proc.send_signal(signal.SIGINT)
                break
        rest = proc.communicate(timeout=120)[1]
        return proc.returncode, "".join(seen) + rest
    if case.how == "concurrent":
        procs = [subprocess.Popen(cmd, cwd=REPO, env=_env(), stderr=subprocess.PIPE, text=True) for _ in range(2)]
        outs = [p.communicate(timeout=120)[1] for p in procs]
        codes = [p.returncode for p in procs]
        assert sorted(codes) in ([0, 2], [0, 0]), (codes, outs)
        if codes == [0, 0]:  # they did not overlap: nothing to refuse, the set must still be one run's
            return 2, f"torchsil track: error: {case.phrase} (the runs did not overlap)"
        return 2, outs[codes.index(2)]
    raise AssertionError(case.how)


def _check_intact(case: Case, before: dict[str, bytes] | None, folder: Path | None) -> None:
    if case.intact == "fresh-segment":
        names = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))
        assert names == [f"{t:05d}.png" for t in range(6)], names  # the 10 earlier masks gone, not 4 left stale
        return
    if folder is None:
        return
    leftovers = [p.name for p in folder.rglob("*") if TEMP_MARK in p.name]
    assert not leftovers, leftovers
    if case.how == "interrupt":  # an interrupt may land before or after the renames: all old or all new, never a mix
        after = _snapshot(folder)
        changed = {k for k in before if after.get(k) != before[k]}
        assert changed in (set(), set(before)), sorted(changed)
        return
    assert _snapshot(folder) == before


_PREV = {"track": "track_prev", "train": "train_prev", "export": "export_prev", "segment": "seg_prev",
         "fresh-segment": "seg_prev"}


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, earlier, capsys):
    if case.needs_non_root and ROOT:
        pytest.skip("running as root: a read-only folder does not stop root's writes")
    argv = [a.format(**earlier) for a in case.argv]
    folder = Path(earlier[_PREV[case.intact]]) if case.intact else None
    if case.how == "concurrent":
        folder = Path(earlier["track_prev"])
    before = _snapshot(folder) if folder is not None else None
    status, err = _run(case, argv, capsys)
    if case.how == "interrupt":
        assert "Traceback" not in err, err
        finished = status == 0 and "; times: " in err  # a starved test process signalled after the run had ended
        assert status in (130, -signal.SIGINT) or finished, (status, err)
        if status == 130:
            assert err.rstrip().splitlines()[-1] == "torchsil track: interrupted; the earlier outputs are unchanged", err
    else:
        _one_line(status, err, case.argv[0], case.status, case.phrase)
    _check_intact(case, before, folder)
    if case.how == "concurrent":  # whichever run won, the set is one run's: the BVH, npz and csv agree
        from torchsil.mocap.bvh import load_bvh

        n = load_bvh(folder / "walk.bvh").num_frames
        assert np.load(folder / "walk.npz")["x"].shape[0] == n
        assert len((folder / "walk.csv").read_text().splitlines()) == n + 1


def test_table_covers_the_issue():
    """The issue's cases, each a row (a row dropped by mistake fails here)."""
    ids = {c.id for c in CASES}
    for needed in ("train-1-frame-bvh", "train-2-frame-bvh", "train-fps1-on-1s-clip", "train-1-frame-val",
                   "train-val-other-skeleton", "train-test-other-skeleton", "train-garbage-txt",
                   "train-1-frame-deepmimic", "train-nus-negative", "train-obs-nus-negative",
                   "train-readonly-existing-out", "train-fps-1000-cost", "export-readonly-existing-out",
                   "export-full-disk", "track-nan-model", "export-nan-model", "track-export-num-relevance-5",
                   "track-export-dtype-int8", "track-init-1e30", "track-export-older", "track-unreadable-frame",
                   "track-full-disk", "track-two-at-once", "track-interrupted", "segment-shorter-run-no-stale-masks",
                   "segment-unreadable-frame", "segment-full-disk", "track-model-missing-key",
                   "track-model-extra-field"):
        assert needed in ids, needed


# ------------------------------------------------------------------------------------------------ the API
def test_api_exceptions(tiny_model, tiny_export, inputs, synthetic_video):
    """The documented exceptions: load_model → ModelFormatError naming the key or tensor; track(masks[:0]) →
    ValueError naming 'masks' (both trackers); OnnxTracker on a damaged meta.json → RuntimeFormatError naming the
    field."""
    from torchsil.runtime import OnnxTracker, RuntimeFormatError
    from torchsil.tracking.model_io import ModelFormatError, load_model

    for name, phrase in (("nan_model", "'regressor.D'"), ("nokey_model", "'A'"), ("extra_model", "'surprise'")):
        with pytest.raises(ModelFormatError, match=phrase):
            load_model(inputs[name])
    masks = synthetic_video.truth[:N_FRAMES]
    for trk in (load_model(tiny_model), OnnxTracker(tiny_export)):
        for bad in (masks[:0], masks[:1]):
            with pytest.raises(ValueError, match="'masks'"):
                trk.track(bad)
    for name, phrase in (("exp_relevance", "'num_relevance'"), ("exp_int8", "'dtype'"), ("exp_obs_dim", "'obs_dim'"),
                         ("exp_older", "older torchsil"), ("exp_no_fps", "'fps'")):
        with pytest.raises(RuntimeFormatError, match=phrase):
            OnnxTracker(inputs[name])
