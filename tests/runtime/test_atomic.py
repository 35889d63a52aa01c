"""runtime.atomic: outputs appear whole or not at all; an interrupt (SIGINT, SIGTERM) mid-write keeps the old file."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from torchsil.runtime.atomic import TEMP_MARK, atomic_dir, atomic_path, atomic_write, write_text

REPO = Path(__file__).resolve().parents[2]


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if TEMP_MARK in p.name)


def test_smoke_write_replace(tmp_path):
    target = tmp_path / "a.csv"
    write_text(target, "old\n")
    with atomic_write(target, "w", newline="") as fh:
        fh.write("new\n")
    assert target.read_text() == "new\n" and leftovers(tmp_path) == []
    with atomic_write(tmp_path / "b.npz", "wb") as fh:
        np.savez(fh, x=np.arange(3))
    assert np.load(tmp_path / "b.npz")["x"].tolist() == [0, 1, 2]
    assert not (tmp_path / "b.npz.npz").exists()


def test_exception_keeps_old_file(tmp_path):
    target = tmp_path / "a.bvh"
    write_text(target, "old")
    with pytest.raises(ZeroDivisionError):
        with atomic_write(target, "w") as fh:
            fh.write("half")
            1 / 0
    assert target.read_text() == "old" and leftovers(tmp_path) == []


def test_atomic_path_keeps_suffix_and_refuses_empty_writer(tmp_path):
    with atomic_path(tmp_path / "v.mp4") as tmp:
        assert tmp.suffix == ".mp4" and tmp.parent == tmp_path and TEMP_MARK in tmp.name
        tmp.write_bytes(b"video")
    assert (tmp_path / "v.mp4").read_bytes() == b"video"
    with pytest.raises(FileNotFoundError, match="wrote nothing"):
        with atomic_path(tmp_path / "w.mp4") as tmp:
            pass  # a writer that failed silently (OpenCV's imwrite and VideoWriter do)
    assert not (tmp_path / "w.mp4").exists() and leftovers(tmp_path) == []


def test_atomic_dir_swaps_whole(tmp_path):
    target = tmp_path / "export"
    target.mkdir()
    (target / "old_only.txt").write_text("old")
    (target / "meta.json").write_text("old")
    with atomic_dir(target) as tmp:
        (tmp / "meta.json").write_text("new")
        assert (target / "meta.json").read_text() == "old"  # not visible until the block ends
    assert sorted(p.name for p in target.iterdir()) == ["meta.json"]  # no stale file of the old export
    assert (target / "meta.json").read_text() == "new" and leftovers(tmp_path) == []
    with pytest.raises(KeyError):
        with atomic_dir(target) as tmp:
            (tmp / "meta.json").write_text("newer")
            raise KeyError("boom")
    assert (target / "meta.json").read_text() == "new" and leftovers(tmp_path) == []
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError):
        with atomic_dir(tmp_path / "file"):
            pass


_CHILD = textwrap.dedent("""
    import signal, sys, time
    # a process started from a non-interactive shell's background job inherits SIGINT ignored (then Python never
    # raises KeyboardInterrupt); the test is about what an interrupt does, so take it as a terminal would deliver it
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from torchsil.runtime.atomic import atomic_write, atomic_dir
    kind, target = sys.argv[1], sys.argv[2]
    if kind == "file":
        with atomic_write(target, "w") as fh:
            for i in range(200_000):                    # a large csv, written row by row
                fh.write(f"{i},{i * 0.5:.6f}\\n")
                if i == 100_000:
                    print("halfway", flush=True)
                    time.sleep(30)                      # the signal arrives here
    else:
        with atomic_dir(target) as tmp:
            (tmp / "meta.json").write_text("new")
            print("halfway", flush=True)
            time.sleep(30)
""")


@pytest.mark.parametrize("kind", ["file", "dir"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_keeps_previous_output(tmp_path, sig, kind):
    target = tmp_path / ("out.csv" if kind == "file" else "export")
    if kind == "file":
        target.write_text("previous\n")
    else:
        target.mkdir()
        (target / "meta.json").write_text("previous")
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, kind, str(target)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
    try:
        assert proc.stdout.readline().strip() == "halfway", proc.stderr.read()
        proc.send_signal(sig)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode != 0
    if kind == "file":
        assert target.read_text() == "previous\n"
    else:
        assert (target / "meta.json").read_text() == "previous"
    assert leftovers(tmp_path) == [], leftovers(tmp_path)
