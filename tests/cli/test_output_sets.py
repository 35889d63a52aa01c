"""`torchsil track | train | export`: one command, one unit of output (:func:`torchsil.runtime.atomic.output_set`).

An error or an interrupt between two outputs leaves every earlier output as it was; a killed run's temporaries and
journal are cleaned / rolled forward by the next run; a second run onto the same output is refused while the first
holds it; a full disk (a real 1 MiB tmpfs where this machine lets us mount one, and a monkeypatched ENOSPC
everywhere) is one line, exit status 2, the earlier outputs intact."""
from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cli_helpers import one_line_error
from synthetic_video import SyntheticVideo
from torchsil.cli import main
from torchsil.runtime.atomic import TEMP_MARK, pending_journals

REPO = Path(__file__).resolve().parents[2]
N_FRAMES = 8


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if TEMP_MARK in p.name or p.name.endswith(".lock"))


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.fixture(scope="module")
def masks_npz(synthetic_video: SyntheticVideo, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("set_masks") / "masks.npz"
    np.savez_compressed(path, masks=synthetic_video.truth[:N_FRAMES])
    return path


def track(capsys, model: Path, masks: Path, out: Path, *extra) -> tuple[int, str]:
    rc = main(["track", "--model", str(model), "--masks", str(masks), "--out", str(out), "--quiet",
               *[str(e) for e in extra]])
    return rc, capsys.readouterr().err


@pytest.fixture
def first_run(tiny_model, masks_npz, tmp_path, capsys) -> tuple[Path, dict[str, bytes]]:
    """An earlier run's outputs (BVH, npz, csv, overlay) in a folder of their own, and their bytes."""
    folder = tmp_path / "run"
    folder.mkdir()
    rc, err = track(capsys, tiny_model, masks_npz, folder / "o.bvh", "--overlay", folder / "o.avi")
    assert rc == 0, err
    old = snapshot(folder)
    assert sorted(old) == ["o.avi", "o.bvh", "o.csv", "o.npz"]
    return folder, old


def test_track_error_or_interrupt_between_outputs_keeps_the_old_set(first_run, tiny_model, masks_npz, capsys,
                                                                     monkeypatch):
    folder, old = first_run
    out = folder / "o.bvh"
    import torchsil.cli.track as T
    import torchsil.cli.track_output as TO

    def enospc(*args, **kwargs):  # the npz, after the BVH was written
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with monkeypatch.context() as m:
        m.setattr(TO.np, "savez", enospc)
        line = one_line_error(*track(capsys, tiny_model, masks_npz, out, "--overlay", folder / "o.avi"), "track",
                              "o.npz", "No space left", "unchanged")
    assert "Traceback" not in line and snapshot(folder) == old and leftovers(folder) == []

    real_overlay = T.write_overlay

    def cut_overlay(path, *args, **kwargs):  # OpenCV's writer on a full disk: no error, a cut file
        real_overlay(path, *args, **kwargs)
        data = Path(path).read_bytes()
        Path(path).write_bytes(data[: len(data) // 3])

    with monkeypatch.context() as m:
        m.setattr(T, "write_overlay", cut_overlay)
        one_line_error(*track(capsys, tiny_model, masks_npz, out, "--overlay", folder / "o.avi"), "track",
                       "--overlay", "o.avi", "unchanged")
    assert snapshot(folder) == old and leftovers(folder) == []

    def interrupted(*args, **kwargs):  # Ctrl-C between the BVH and the tables
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(T, "write_tables", interrupted)
        rc, err = track(capsys, tiny_model, masks_npz, out)
    assert rc == 130 and "interrupted; the earlier outputs are unchanged" in err  # one line, the shell's 128 + 2
    assert snapshot(folder) == old and leftovers(folder) == []
    capsys.readouterr()


_SLOW_TRACK = textwrap.dedent("""
    import sys, time
    import torchsil.cli.track as T
    real = T._read_input
    def slow(*args, **kwargs):          # the lock is held from here on: say so, then take a while
        print("locked", flush=True)
        time.sleep(2.0)
        return real(*args, **kwargs)
    T._read_input = slow
    from torchsil.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def test_concurrent_track_runs_second_is_refused(tiny_model, masks_npz, tmp_path, capsys):
    out = tmp_path / "o.bvh"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")]), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_TRACK, "track", "--model", str(tiny_model), "--masks",
                             str(masks_npz), "--out", str(out), "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
    try:
        assert proc.stdout.readline().strip() == "locked", proc.stderr.read()
        one_line_error(*track(capsys, tiny_model, masks_npz, out), "track", "--out", "another torchsil run",
                       f"pid {proc.pid}")
        assert proc.wait(timeout=120) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.bvh", "o.csv", "o.npz"]  # the first run's, whole
    assert np.load(out.with_suffix(".npz"))["x"].shape[0] == N_FRAMES
    assert len(out.with_suffix(".csv").read_text().splitlines()) == N_FRAMES + 1


def test_next_run_rolls_forward_and_cleans_a_killed_run(tiny_model, masks_npz, tmp_path, capsys):
    """A run killed mid-commit left a journal (its csv not yet renamed) and a killed run left temporaries: the
    next run (here one that then fails on its input) completes the first and removes the second's."""
    pid = dead_pid()
    (tmp_path / "o.csv").write_text("old csv\n")
    temp_csv = tmp_path / f".o{TEMP_MARK}{pid}-0-abc.csv"
    temp_csv.write_text("new csv\n")
    journal = tmp_path / f".outputs{TEMP_MARK}{pid}-0-abc.journal"
    journal.write_text(json.dumps({"format": "torchsil-output-set", "version": 1, "remove": [],
                                   "entries": [{"temp": temp_csv.name, "final": "o.csv", "trash": None}],
                                   "journals": [journal.name]}))
    (tmp_path / f".o{TEMP_MARK}{pid}-0-xyz.bvh").write_text("half a BVH")
    (tmp_path / f".onnx{TEMP_MARK}{pid}-0-q-old").mkdir()  # an export's old folder, killed before its deletion
    one = tmp_path / "one.npz"
    np.savez(one, masks=np.load(masks_npz)["masks"][:1])
    one_line_error(*track(capsys, tiny_model, one, tmp_path / "o.bvh"), "track", "at least 2 frames")
    assert (tmp_path / "o.csv").read_text() == "new csv\n"
    assert leftovers(tmp_path) == [] and pending_journals(tmp_path) == []


def test_train_outputs_are_one_set(tiny_training, tmp_path, monkeypatch):
    """model.pt, report.json and the plots: a failure at model.pt (torch.save on a full disk) or between model.pt
    and report.json leaves the earlier three; success replaces all (and a stale plot goes)."""
    import torch

    import torchsil.training.plots as P
    import torchsil.training.report as R
    from torchsil.runtime.atomic import OutputError, output_set

    out = tmp_path / "run"
    out.mkdir()
    for name in ("model.pt", "report.json", "fig5_tracks.png", "fig3_damping.png"):
        (out / name).write_bytes(b"old " + name.encode())
    old = snapshot(out)
    png = (tiny_training.out / "strip.png").read_bytes()

    def fake_plots(folder, **kwargs):  # the real plots need the whole training's results; the set is what counts
        paths = [Path(folder) / n for n in ("fig5_tracks.png", "fig2_activity.png", "strip.png")]
        for p in paths:
            p.write_bytes(png)
        return paths

    monkeypatch.setattr(P, "plot_report", fake_plots)
    stub = SimpleNamespace(x_test=None, estimates={}, joint=None, test=None, camera=None)
    cfg = SimpleNamespace(out=str(out), **{k: getattr(tiny_training.config, k) for k in ("fps",)})
    monkeypatch.setattr(R, "asdict", lambda c: {"out": c.out})

    def save(extra=None):
        with output_set([out / "model.pt", out / "report.json"], remove=R.stale_plots(out, sweep=False)) as outs:
            R.save_outputs(cfg, tiny_training.tracker, renders=stub, features=stub, evaluation=stub,
                           damping_sweep=[], outs=outs)
            if extra is not None:
                extra()
            R.write_json(out / "report.json", {"new": True}, outs=outs)

    def full_disk(*args, **kwargs):
        raise RuntimeError("[enforce fail at inline_container.cc:603] . PytorchStreamWriter failed writing file")

    with monkeypatch.context() as m:
        m.setattr(R, "save_model", full_disk)
        with pytest.raises(OutputError, match="model.pt.*disk full"):
            save()
    assert snapshot(out) == old and leftovers(out) == []
    with pytest.raises(KeyboardInterrupt):
        save(extra=lambda: (_ for _ in ()).throw(KeyboardInterrupt))
    assert snapshot(out) == old and leftovers(out) == []
    save()
    assert json.loads((out / "report.json").read_text()) == {"new": True}
    assert sorted(p.name for p in out.iterdir()) == ["fig2_activity.png", "fig5_tracks.png", "model.pt",
                                                     "report.json", "strip.png"]
    assert "regressor" in torch.load(out / "model.pt", weights_only=True) and leftovers(out) == []


def _mount_tmpfs(where: Path, size: str) -> None:
    where.mkdir()
    if sys.platform != "linux":
        pytest.skip("a tmpfs full disk needs Linux")
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {proc.stderr.strip()}")


def test_full_and_read_only_disk(tiny_model, tiny_export, masks_npz, tmp_path, capsys):
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "1m")
    try:
        out = disk / "o.bvh"
        rc, err = track(capsys, tiny_model, masks_npz, out, "--overlay", disk / "o.avi")
        assert rc == 0, err
        old = snapshot(disk)
        tables = sum(len(old[n]) for n in ("o.bvh", "o.npz", "o.csv"))
        for room, where in [(24 * 1024, "--out"), (tables + 16 * 1024, "--overlay")]:  # full at the npz, the overlay
            st = os.statvfs(disk)
            (disk / "filler").write_bytes(b"\0" * max(0, st.f_bavail * st.f_frsize - room))
            line = one_line_error(*track(capsys, tiny_model, masks_npz, out, "--overlay", disk / "o.avi"), "track",
                                  "cannot write", where, "unchanged")
            assert "Traceback" not in line
            (disk / "filler").unlink()
            assert snapshot(disk) == old and leftovers(disk) == []
        subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
        one_line_error(*track(capsys, tiny_model, masks_npz, out), "track", "--out")
        export = disk / "onnx"
        assert not export.exists()
        one_line_error(*main_err(capsys, "export", "--model", tiny_model, "--out", export), "export", "--out")
        one_line_error(*main_err(capsys, "train", "--out", disk), "train", "--out", "writable")  # before training
        assert snapshot(disk) == old
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


def main_err(capsys, *argv) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err
