"""Atomic outputs: a file (or a folder) appears whole under its name, or not at all, and the old one stays.

Every writer goes to a temporary name beside the target (same folder, so the final :func:`os.replace` is a rename
on one file system), flushes and fsyncs, then renames over the target. On any exception, on Ctrl-C (SIGINT) and
on SIGTERM the temporary file is removed and the previous output is left as it was. SIGTERM is turned into
``SystemExit(143)`` while a write is open (only where no handler of the program's own is installed, and only in
the main thread), so the ``finally`` clauses run; the old handler comes back afterwards.

    with atomic_write("out.csv", "w", newline="") as fh:   # a file object
        fh.write("...")
    with atomic_path("walk.mp4") as tmp:                   # a path for writers that want one (keeps the suffix)
        cv2.VideoWriter(str(tmp), ...)
    with atomic_dir("exports/default") as tmp:             # a folder, swapped in whole
        export_into(tmp)

Example:
    >>> import os, tempfile
    >>> d = tempfile.mkdtemp()
    >>> with atomic_write(os.path.join(d, "a.txt"), "w") as fh:
    ...     _ = fh.write("hello")
    >>> open(os.path.join(d, "a.txt")).read(), sorted(os.listdir(d))
    ('hello', ['a.txt'])
"""
from __future__ import annotations

import contextlib
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path
from typing import IO, Any, Iterator

__all__ = ["atomic_write", "atomic_path", "atomic_dir", "write_text", "TEMP_MARK"]

TEMP_MARK = ".tmp-"  # every temporary name holds this (tests look for leftovers by it)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _raise_terminated(signum, frame) -> None:  # pragma: no cover - exercised in a child process
    raise SystemExit(128 + signum)


@contextlib.contextmanager
def _sigterm_as_exit() -> Iterator[None]:
    """SIGTERM raises SystemExit while inside (main thread, default handler only), so cleanups run."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.getsignal(signal.SIGTERM)
    if old is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _temp_name(path: Path) -> str:
    return f".{path.stem}{TEMP_MARK}"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` with the same suffix; renamed onto ``path`` when the block succeeds.

    For writers that take a file name (OpenCV's VideoWriter picks its container by the suffix, ``torch.save``,
    matplotlib). The file is fsynced before the rename and gets the permissions a plain ``open`` would give.

    Args:
        path: the final file; its folder must exist.

    Raises:
        FileNotFoundError: the folder does not exist. Whatever the block raises (the temporary file removed).
    """
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=_temp_name(path), suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    tmp.unlink()  # the name is reserved, the file left to the writer: a writer that fails silently writes none
    with _sigterm_as_exit():
        try:
            yield tmp
            if not tmp.exists():
                raise FileNotFoundError(f"the writer of '{path}' wrote nothing (no file at {tmp})")
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, path)
            _fsync_dir(path.parent)
        finally:
            if tmp.exists():
                tmp.unlink()


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **open_kwargs: Any) -> Iterator[IO]:
    """An open file object on a temporary file beside ``path``; flushed, fsynced and renamed onto ``path`` on success.

    Args:
        path: the final file; its folder must exist.
        mode: ``"w"`` (text) or ``"wb"`` (binary).
        open_kwargs: passed to :func:`open` (``encoding``, ``newline``).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"'mode' must be 'w' or 'wb', got {mode!r} instead")
    with atomic_path(path) as tmp:
        with open(tmp, mode, **open_kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` atomically; return the path."""
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
    return Path(path)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary folder beside ``path``, swapped in whole when the block succeeds.

    The swap: the old folder (if any) is renamed away, the new one renamed in, the old one deleted. Between the
    two renames (microseconds) the name is absent; a crash there leaves the old folder under a ``.tmp-`` name
    beside it, never a mixture of old and new files.

    Args:
        path: the final folder; its parent must exist. An existing *file* there is refused (NotADirectoryError).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"'{path}' exists and is not a folder")
    tmp = Path(tempfile.mkdtemp(prefix=_temp_name(path), dir=path.parent))
    with _sigterm_as_exit():
        try:
            yield tmp
            os.chmod(tmp, 0o777 & ~_umask())
            old = None
            if path.exists():
                old = Path(tempfile.mkdtemp(prefix=_temp_name(path) + "old-", dir=path.parent))
                os.replace(path, old / path.name)
            os.replace(tmp, path)
            _fsync_dir(path.parent)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
