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


# ------------------------------------------------------------------------------------------------ output sets
from torchsil.runtime.atomic import (OutputBusy, OutputError, check_bvh, check_lines,  # noqa: E402
                                     check_npz, check_png, check_video, output_lock, output_set, pending_journals,
                                     recover)


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_output_set_all_or_nothing(tmp_path):
    a, b, c = tmp_path / "a.bvh", tmp_path / "a.npz", tmp_path / "a.csv"
    for p in (a, b, c):
        p.write_text("old")
    with pytest.raises(ZeroDivisionError):  # an error between two files: nothing renamed
        with output_set([a, b]) as outs:
            outs[a].write_text("new")
            1 / 0
    assert a.read_text() == b.read_text() == "old" and leftovers(tmp_path) == []
    with pytest.raises(OutputError, match="a.npz.*wrote nothing"):  # a member never written: nothing renamed
        with output_set([a, b]) as outs:
            outs[a].write_text("new")
    assert a.read_text() == "old" and leftovers(tmp_path) == []
    with pytest.raises(OutputError, match="a.npz.*disk full") as info:  # an OSError names the final output
        with output_set([a, b]) as outs:
            with outs.writing(b):
                raise OSError(28, "No space left on device (disk full)")
    assert info.value.path == b and not info.value.partial and a.read_text() == "old"
    with output_set([a, b], remove=[c]) as outs:
        for p in (a, b):
            outs[p].write_text("new")
        assert a.read_text() == "old" and c.exists()  # nothing visible until the block ends
    assert a.read_text() == b.read_text() == "new" and not c.exists() and leftovers(tmp_path) == []
    assert pending_journals(tmp_path) == []


_KILLER = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    import torchsil.runtime.atomic as A
    k, sig, root = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
    signal.signal(signal.SIGINT, signal.default_int_handler)
    calls = [0]
    def counted(real):
        def f(src, dst):
            calls[0] += 1
            if calls[0] == k:
                os.kill(os.getpid(), sig)     # SIGKILL: dies here; SIGINT: deferred until the renames are done
            return real(src, dst)
        return f
    A.os.replace, A.os.rename = counted(os.replace), counted(os.rename)
    with A.output_set([root / "a.txt", root / "b.txt", root / "sub" / "c.txt"], dirs=[root / "d"]) as outs:
        for name in ("a.txt", "b.txt", "sub/c.txt"):
            outs[root / name].write_text("new")
        (outs[root / "d"] / "f.txt").write_text("new")
""")


def _state(root: Path) -> dict:
    files = ["a.txt", "b.txt", "sub/c.txt", "d/f.txt"]
    return {n: (root / n).read_text() if (root / n).exists() else None for n in files} | {
        "d": sorted(p.name for p in (root / "d").iterdir()) if (root / "d").is_dir() else None}


@pytest.mark.parametrize("k", range(1, 9))
def test_kill_mid_commit_is_rolled_forward(tmp_path, k):
    """SIGKILL at the k-th rename of a commit (two journals, three files in two folders, a folder swap): the next
    run's recover() leaves exactly the old set or exactly the new one, and the new one wherever a final had
    changed; no temporary, journal or old folder is left."""
    (tmp_path / "sub").mkdir()
    (tmp_path / "d").mkdir()
    for name in ("a.txt", "b.txt", "sub/c.txt", "d/f.txt"):
        (tmp_path / name).write_text("old")
    (tmp_path / "d" / "stale.txt").write_text("old")
    old = _state(tmp_path)
    new = {n: "new" for n in ("a.txt", "b.txt", "sub/c.txt", "d/f.txt")} | {"d": ["f.txt"]}
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", _KILLER, str(k), str(int(signal.SIGKILL)), str(tmp_path)],
                          env=env, capture_output=True, text=True, timeout=60)
    killed = proc.returncode == -signal.SIGKILL
    assert killed or (k > 7 and proc.returncode == 0), proc.stderr
    seen = _state(tmp_path)
    changed = any(seen[n] != old[n] for n in old)
    folders = [tmp_path, tmp_path / "sub"] if k % 2 else [tmp_path / "sub", tmp_path]  # either folder first
    for f in folders:
        recover(f)
    after = _state(tmp_path)
    assert after in (old, new), (k, seen, after)
    if changed:
        assert after == new, (k, seen, after)
    assert leftovers(tmp_path) == [] and leftovers(tmp_path / "sub") == []


def test_interrupt_during_commit_is_deferred(tmp_path):
    """SIGINT arriving during the renames waits for them: all new, then KeyboardInterrupt."""
    (tmp_path / "sub").mkdir()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", _KILLER, "3", str(int(signal.SIGINT)), str(tmp_path)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode in (1, -signal.SIGINT) and "KeyboardInterrupt" in proc.stderr, proc.stderr
    assert _state(tmp_path) == {"a.txt": "new", "b.txt": "new", "sub/c.txt": "new", "d/f.txt": "new", "d": ["f.txt"]}
    assert leftovers(tmp_path) == [] and pending_journals(tmp_path) == []


def test_recover_removes_only_dead_owners(tmp_path):
    dead, me = _dead_pid(), os.getpid()
    names = {f".a{TEMP_MARK}{dead}-0-xyz.bvh": False, f".export{TEMP_MARK}{dead}-0-abc": False,  # dead: removed
             f".export{TEMP_MARK}{dead}-0-abc-old": False,
             f".a{TEMP_MARK}{me}-0-xyz.bvh": True,  # alive (this process): kept
             f".a{TEMP_MARK}q1w2e3.bvh": True}  # the older form, owner unknown: kept
    for n in names:
        if "export" in n:
            (tmp_path / n).mkdir()
            (tmp_path / n / "meta.json").write_text("{}")
        else:
            (tmp_path / n).write_text("x")
    recover(tmp_path)
    assert {n: (tmp_path / n).exists() for n in names} == names


def test_output_lock_refuses_second_holder(tmp_path):
    out = tmp_path / "new" / "deeper" / "walk.bvh"
    with output_lock([out]):
        assert out.parent.is_dir()
        with pytest.raises(OutputBusy, match=f"pid {os.getpid()}") as info:
            with output_lock([out]):
                pass
        assert info.value.path == out and info.value.pid == os.getpid()
        code = "import sys; from torchsil.runtime.atomic import output_lock\nwith output_lock([sys.argv[1]]): pass"
        proc = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True,
                              env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
        assert proc.returncode == 1 and "OutputBusy" in proc.stderr and str(os.getpid()) in proc.stderr
    assert not (tmp_path / "new").exists()  # the folders it made, still empty, are gone with the lock file
    with output_lock([out]):
        pass


def test_read_backs_catch_cut_files(tmp_path):
    import cv2

    npz = tmp_path / "t.npz"
    np.savez(npz, x=np.arange(1000.0))
    check_npz(npz, ["x"])
    with pytest.raises(OSError, match="lacks"):
        check_npz(npz, ["x", "y"])
    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    for i in range(6):
        writer.write(np.full((24, 32, 3), 40 * i, np.uint8))
    writer.release()
    check_video(video, 6)
    with pytest.raises(OSError, match="of 7 frames"):
        check_video(video, 7)
    png = tmp_path / "p.png"
    cv2.imwrite(str(png), np.zeros((8, 8), np.uint8))
    check_png(png)
    bvh = tmp_path / "m.bvh"
    bvh.write_text("HIERARCHY\nROOT a\n{\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n0 1 2\n3 4 5\n")
    check_bvh(bvh, 2)
    text = tmp_path / "t.csv"
    text.write_text("h\n1\n2\n")
    check_lines(text, 3)
    for path, check in [(npz, lambda p: check_npz(p, ["x"])), (video, lambda p: check_video(p, 6)),
                        (png, check_png), (bvh, lambda p: check_bvh(p, 2)), (text, lambda p: check_lines(p, 3))]:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])  # what a full disk leaves
        with pytest.raises(OSError):
            check(path)
        path.write_bytes(b"")
        with pytest.raises(OSError, match="empty"):
            check(path)


@pytest.mark.parametrize("k", [2, 3, 5])
def test_readers_settle_a_cut_commit(tmp_path, k):
    """A reader (settle, which read_model_file and OnnxTracker call first) completes a commit cut by SIGKILL, so it
    reads one set; a journal it cannot complete is one clear error."""
    from torchsil.runtime.atomic import UnsettledOutput, settle

    (tmp_path / "sub").mkdir()
    (tmp_path / "d").mkdir()
    for name in ("a.txt", "b.txt", "sub/c.txt", "d/f.txt"):
        (tmp_path / name).write_text("old")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", _KILLER, str(k), str(int(signal.SIGKILL)), str(tmp_path)],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert pending_journals(tmp_path) or pending_journals(tmp_path / "sub")
    settle(tmp_path / "a.txt")
    settle(tmp_path / "sub" / "c.txt")
    assert pending_journals(tmp_path) == [] and pending_journals(tmp_path / "sub") == []
    assert len({(tmp_path / n).read_text() for n in ("a.txt", "b.txt", "sub/c.txt")}) == 1  # one set, old or new
    import torchsil.runtime.atomic as A

    # a commit that does not end (its owner, this process, alive): the reader waits, then says so
    (tmp_path / f"a.txt{TEMP_MARK}{A._owner()}-zz{A.JOURNAL_SUFFIX}").write_text("{}")
    with pytest.raises(UnsettledOutput, match="unfinished commit"):
        settle(tmp_path / "a.txt", wait_s=0.1)
