"""Atomic outputs: a file, a folder or a whole set of them appears whole under its names, or not at all.

Every writer goes to a temporary name beside its target (same folder, so the final :func:`os.replace` is a rename
on one file system), and the temporaries are flushed, fsynced and renamed over the targets only when everything
was written. On any exception, on Ctrl-C (SIGINT) and on SIGTERM the temporaries are removed and the previous
outputs are left as they were. SIGTERM is turned into ``SystemExit(143)`` while a write is open (only where no
handler of the program's own is installed, and only in the main thread), so the ``finally`` clauses run; the old
handler comes back afterwards.

    with atomic_write("out.csv", "w", newline="") as fh:   # a file object
        fh.write("...")
    with atomic_path("walk.mp4") as tmp:                   # a path for writers that want one (keeps the suffix)
        cv2.VideoWriter(str(tmp), ...)
    with atomic_dir("exports/default") as tmp:             # a folder, swapped in whole
        export_into(tmp)
    with output_set(["walk.bvh", "walk.npz"]) as outs:     # one command's outputs: all new, or all old
        with outs.writing("walk.bvh") as tmp:              # OSError inside → OutputError naming walk.bvh
            write_bvh(tmp, ...)
            check_bvh(tmp, frames=T)                       # read back before anything is renamed
        ...
    with output_lock(["walk.bvh"]):                        # a second run onto the same output: OutputBusy
        ...

**The guarantee of** :func:`output_set`. While the block runs nothing under a final name changes. When it ends
without an exception, every temporary is fsynced, then a journal (the list temporary → final, and the finals to
delete) is written under a temporary name, fsynced and renamed to ``.outputs.tmp-<owner>.journal`` in every folder
the set writes to, and the renames are made with SIGINT and SIGTERM deferred until they are done (a signal that
arrived meanwhile is delivered right after); then the journals are removed. So after a return, an exception or a
catchable signal the finals are either all new or all as before. Only a process killed *during the renames*
(SIGKILL, power loss: a few milliseconds) can leave a mixture, and then the journal is on disk: the next
:func:`output_set` or :func:`output_lock` in any of those folders (every torchsil command that writes there) rolls
the set forward before it does anything else, so the mixture lasts until the next torchsil run writing there and
never reaches that run's reader. :func:`pending_journals` lets a reader see that a folder has a set to roll forward.

**Temporaries of killed runs.** Every temporary name holds :data:`TEMP_MARK` followed by its owner
(``<pid>-<start>``: the process id and its start time, so a reused pid does not count as alive). :func:`recover`
(called by :func:`output_set` and :func:`output_lock`) rolls forward the journals whose owner is gone, then removes
the temporary files and folders (``atomic_dir``'s ``.tmp-`` folders and their ``-old`` halves included) whose owner
is gone. Names of the older form (no owner) are left alone: their owner cannot be told.

Example:
    >>> import os, tempfile
    >>> d = tempfile.mkdtemp()
    >>> with atomic_write(os.path.join(d, "a.txt"), "w") as fh:
    ...     _ = fh.write("hello")
    >>> open(os.path.join(d, "a.txt")).read(), sorted(os.listdir(d))
    ('hello', ['a.txt'])
    >>> with output_set([os.path.join(d, "a.txt"), os.path.join(d, "b.txt")]) as outs:
    ...     for name in ("a.txt", "b.txt"):
    ...         with outs.writing(os.path.join(d, name)) as tmp:
    ...             _ = tmp.write_text(name.upper())
    >>> open(os.path.join(d, "a.txt")).read(), sorted(os.listdir(d))
    ('A.TXT', ['a.txt', 'b.txt'])
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import tempfile
import threading
from pathlib import Path
from typing import IO, Any, Iterable, Iterator, Sequence

__all__ = ["atomic_write", "atomic_path", "atomic_dir", "write_text", "TEMP_MARK", "output_set", "OutputSet",
           "OutputError", "output_lock", "OutputBusy", "recover", "pending_journals", "check_writable", "scratch_dir",
           "check_npz", "check_video", "check_png", "check_bvh", "check_lines", "check_json", "settle",
           "UnsettledOutput"]

TEMP_MARK = ".tmp-"  # every temporary name holds this (tests look for leftovers by it)
JOURNAL_SUFFIX = ".journal"
LOCK_SUFFIX = ".lock"  # the lock file of output X is '.X.lock' beside it (removed when the lock is released)
_OWNER_RE = re.compile(re.escape(TEMP_MARK) + r"(\d+)-(\d+)-")


class OutputError(OSError):
    """Writing (or reading back) one output failed. ``path`` is the final output, not its temporary file;
    ``reason`` says what went wrong (``strerror`` of the OSError behind it, where there was one); ``partial``:
    the failure came during the renames (the journal stays, and the next run writing there completes the set),
    else no final output was touched."""

    def __init__(self, path: str | os.PathLike, reason: str, errno: int | None = None, partial: bool = False):
        super().__init__(errno, reason)
        self.path = Path(os.path.abspath(path))
        self.reason = reason
        self.partial = partial

    def __str__(self) -> str:
        return f"cannot write '{self.path}': {self.reason}"


class OutputBusy(Exception):
    """Another process holds the lock of an output (:func:`output_lock`); ``pid`` is its process id where known."""

    def __init__(self, path: str | os.PathLike, pid: int | None):
        self.path, self.pid = Path(path), pid
        who = f"pid {pid}" if pid is not None else "a process"
        super().__init__(f"'{self.path}' is being written by another run ({who})")


# ------------------------------------------------------------------------------------------------ owners
def _start_ticks(pid: int) -> tuple[int, str]:
    """The start time of ``pid`` (clock ticks after boot; 0 where unknown) and its state letter ('' unknown)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            data = fh.read()
        fields = data[data.rindex(b")") + 2:].split()
        return int(fields[19]), fields[0].decode()
    except (OSError, ValueError, IndexError):
        return 0, ""


_OWNER: dict[int, str] = {}


def _owner() -> str:
    """``<pid>-<start>`` of this process (recomputed after a fork)."""
    pid = os.getpid()
    if pid not in _OWNER:
        _OWNER[pid] = f"{pid}-{_start_ticks(pid)[0]}"
    return _OWNER[pid]


def _owner_alive(pid: int, start: int) -> bool:
    """Whether the process that made a name is still running (this process counts as alive)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: alive, another user's
        pass
    ticks, state = _start_ticks(pid)
    if state == "Z":  # killed, not yet reaped
        return False
    return not (start and ticks and ticks != start)


def _owner_of(name: str) -> tuple[int, int] | None:
    m = _OWNER_RE.search(name)
    return (int(m.group(1)), int(m.group(2))) if m else None


# ------------------------------------------------------------------------------------------------ signals
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _raise_terminated(signum, frame) -> None:  # pragma: no cover - exercised in a child process
    raise SystemExit(128 + signum)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def _sigterm_as_exit() -> Iterator[None]:
    """SIGTERM raises SystemExit while inside (main thread, default handler only), so cleanups run."""
    if not _main_thread():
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


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM held back while inside (main thread only); one that arrived is raised again after."""
    if not _main_thread():
        yield
        return
    caught: list[int] = []
    sigs = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.getsignal(s) for s in sigs}
    for s in sigs:
        if old[s] is not signal.SIG_IGN and old[s] is not None:
            signal.signal(s, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for s in sigs:
            if old[s] is not None:
                signal.signal(s, old[s])
        for s in dict.fromkeys(caught):
            signal.raise_signal(s)


# ------------------------------------------------------------------------------------------------ helpers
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


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


def _fsync_tree(folder: Path) -> None:
    for root, _, files in os.walk(folder):
        for f in files:
            _fsync_file(Path(root) / f)
        _fsync_dir(Path(root))


def _temp_name(path: Path) -> str:
    return f".{path.stem}{TEMP_MARK}{_owner()}-"


def _reserve(path: Path) -> Path:
    """A fresh temporary file name beside ``path`` with its suffix; the name is reserved, no file is left."""
    fd, name = tempfile.mkstemp(prefix=_temp_name(path), suffix=path.suffix, dir=path.parent)
    os.close(fd)
    os.unlink(name)  # the writer makes the file: a writer that fails silently writes none
    return Path(name)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


# ------------------------------------------------------------------------------------------------ one file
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
    tmp = _reserve(path)
    with _sigterm_as_exit():
        try:
            yield tmp
            if not tmp.exists():
                raise FileNotFoundError(f"the writer of '{path}' wrote nothing (no file at {tmp})")
            _fsync_file(tmp)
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
    """A temporary folder beside ``path``, swapped in whole when the block succeeds (an :func:`output_set` of one
    folder).

    The swap: the old folder (if any) is renamed away, the new one renamed in, the old one deleted, under a journal:
    a crash between the two renames (microseconds) is rolled forward by the next run writing beside ``path``
    (:func:`recover`), never a mixture of old and new files.

    Args:
        path: the final folder; its parent must exist. An existing *file* there is refused (NotADirectoryError).
    """
    with output_set([], dirs=[path]) as outs:
        yield outs[path]


# ------------------------------------------------------------------------------------------------ journals
def _journal_paths(journal: Path, data: dict) -> tuple[list[tuple[Path, Path, Path | None]], list[Path],
                                                       list[Path]]:
    base = journal.parent
    at = lambda rel: Path(os.path.normpath(base / rel))  # noqa: E731
    entries = [(at(e["temp"]), at(e["final"]), at(e["trash"]) if e.get("trash") else None) for e in data["entries"]]
    return entries, [at(r) for r in data.get("remove", [])], [at(j) for j in data.get("journals", [])]


def _roll_forward(journal: Path) -> list[Path]:
    """Complete the commit a journal describes (idempotent: every step checks what is done); return the old
    folders left to delete.

    The commit point is the moment the last copy of the journal (one per folder of the set) is in place: the
    renames start only then, and the copies are removed only after the last rename. So a journal with a copy
    missing is either of a commit that never began (its temporaries are deleted: the old set stays) or of one
    whose renames are all done (nothing left to delete); a journal that does not parse never began either.
    """
    try:
        data = json.loads(journal.read_text(encoding="utf-8"))
        entries, removes, journals = _journal_paths(journal, data)
    except (ValueError, KeyError, TypeError):
        journal.unlink()
        return []
    if not all(os.path.lexists(j) for j in journals):  # never began, or finished: abandon what is left
        for temp, _, _ in entries:
            _remove(temp)
        for j in journals:
            _remove(j)
        return []
    trash: list[Path] = []
    for temp, final, old in entries:
        if not os.path.lexists(temp):
            continue  # renamed already
        with contextlib.suppress(FileNotFoundError):  # FileNotFoundError: another recovery got there first
            if old is not None and os.path.lexists(final):
                os.rename(final, old)
            os.replace(temp, final)
        if old is not None:
            trash.append(old)
    for r in removes:
        _remove(r)
    folders = {f.parent for _, f, _ in entries} | {r.parent for r in removes}
    for folder in folders:
        _fsync_dir(folder)
    for j in journals:
        with contextlib.suppress(FileNotFoundError):
            j.unlink()
    for folder in {j.parent for j in journals}:
        _fsync_dir(folder)
    return trash + [old for _, _, old in entries if old is not None and old not in trash]


def _entries(folder: Path) -> list[str]:
    try:
        return os.listdir(folder)
    except OSError:
        return []


def pending_journals(folder: str | os.PathLike) -> list[Path]:
    """The journals in ``folder`` of sets whose commit has not finished (their owner alive or gone)."""
    folder = Path(folder)
    return sorted(folder / n for n in _entries(folder) if TEMP_MARK in n and n.endswith(JOURNAL_SUFFIX))


def recover(folder: str | os.PathLike) -> list[Path]:
    """Roll forward the journals of finished processes in ``folder``, then remove their temporaries.

    Only names of the form ``...{TEMP_MARK}<pid>-<start>-...`` whose process is gone are touched (another running
    command's temporaries stay). Returns the paths that were rolled forward or removed. Errors are not raised:
    what cannot be done now is left for the next run.
    """
    folder = Path(folder)
    done: list[Path] = []
    for journal in pending_journals(folder):
        owner = _owner_of(journal.name)
        if owner is None or _owner_alive(*owner):
            continue
        try:
            for old in _roll_forward(journal):
                _remove(old)
            done.append(journal)
        except OSError:
            continue
    for name in _entries(folder):
        owner = _owner_of(name)
        if owner is None or name.endswith(JOURNAL_SUFFIX) or _owner_alive(*owner):
            continue
        with contextlib.suppress(OSError):
            _remove(folder / name)
            done.append(folder / name)
    return done


class UnsettledOutput(OSError):
    """A reader found the commit of an output set unfinished in a folder and could not complete it."""


def settle(path: str | os.PathLike, wait_s: float = 2.0) -> None:
    """For readers: make sure what they read in ``path``'s folder is one set, not a mixture of two.

    A set whose commit was cut (SIGKILL, power loss) leaves its journal; :func:`recover` completes it. A commit in
    progress (its owner alive) takes milliseconds: this waits up to ``wait_s`` for it. ``path`` is the file or folder
    about to be read; its folder, and for a folder its parent too (a folder is swapped in from there), are settled.

    Raises:
        UnsettledOutput: a journal is still there afterwards (a folder that cannot be written, a commit that does not
        end); the message names the folder and says what to do.
    """
    import time

    path = Path(path)
    folders = [path, path.parent] if path.is_dir() else [path.parent]
    deadline = time.monotonic() + wait_s
    for folder in folders:
        while pending_journals(folder):
            recover(folder)
            left = pending_journals(folder)
            if not left:
                break
            if time.monotonic() > deadline:
                raise UnsettledOutput(None, f"'{folder}' holds the unfinished commit of an interrupted torchsil run "
                                      f"({left[0].name}) that cannot be completed now: run the command that wrote "
                                      f"it again, or make the folder writable so that it can be completed")
            time.sleep(0.05)


# ------------------------------------------------------------------------------------------------ output sets
class OutputSet:
    """The temporaries of one :func:`output_set`: ``outs[final]`` is the temporary path to write ``final`` to."""

    def __init__(self, temps: dict[Path, Path], dirs: set[Path]):
        self._temps, self._dirs = temps, dirs

    @staticmethod
    def _key(final: str | os.PathLike) -> Path:
        return Path(os.path.abspath(final))

    def __getitem__(self, final: str | os.PathLike) -> Path:
        try:
            return self._temps[self._key(final)]
        except KeyError:
            raise KeyError(f"'{final}' is not an output of this set ({sorted(map(str, self._temps))})") from None

    def __contains__(self, final: str | os.PathLike) -> bool:
        return self._key(final) in self._temps

    @property
    def finals(self) -> list[Path]:
        return list(self._temps)

    def add(self, final: str | os.PathLike) -> Path:
        """Make ``final`` (a file, in an existing folder) one more output of the set; return its temporary path."""
        key = self._key(final)
        if key in self._temps:
            raise ValueError(f"'{final}' is an output of this set already")
        if key.is_dir():
            raise IsADirectoryError(f"'{final}' is a folder, expected a file name")
        self._temps[key] = _reserve(key)
        return self._temps[key]

    @contextlib.contextmanager
    def writing(self, final: str | os.PathLike) -> Iterator[Path]:
        """The temporary path of ``final``; an OSError inside (ENOSPC, EACCES, EIO, a failed read-back) becomes an
        :class:`OutputError` naming ``final``."""
        temp = self[final]
        try:
            yield temp
        except OutputError:
            raise
        except OSError as err:
            raise OutputError(final, err.strerror or str(err), err.errno) from err


def _relative(path: Path, base: Path) -> str:
    return os.path.relpath(path, base)


def _write_journals(entries: list[tuple[Path, Path, Path | None]], removes: list[Path]) -> list[Path]:
    """The journal, fsynced, in every folder of the set; returns their paths."""
    folders = list(dict.fromkeys([f.parent for _, f, _ in entries] + [r.parent for r in removes]))
    names = [_reserve(d / f"outputs{JOURNAL_SUFFIX}") for d in folders]
    for journal in names:
        base = journal.parent
        data = {"format": "torchsil-output-set", "version": 1,
                "entries": [{"temp": _relative(t, base), "final": _relative(f, base),
                             "trash": _relative(o, base) if o is not None else None} for t, f, o in entries],
                "remove": [_relative(r, base) for r in removes],
                "journals": [_relative(j, base) for j in names]}
        part = journal.with_name(journal.name + "-part")
        try:
            with open(part, "w", encoding="utf-8") as fh:
                json.dump(data, fh)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(part, journal)  # a journal under its name is always whole
        except BaseException:
            for j in names:
                _remove(j)
            _remove(part)
            raise
        _fsync_dir(base)
    return names


@contextlib.contextmanager
def output_set(files: Sequence[str | os.PathLike], *, dirs: Sequence[str | os.PathLike] = (),
               remove: Iterable[str | os.PathLike] = ()) -> Iterator[OutputSet]:
    """Write several outputs as one unit: when the block ends, all are renamed in, or (on any exception or
    interrupt) none is and every temporary is removed. See the module docstring for the exact guarantee.

    Args:
        files: the final files (each folder must exist); the block writes each one to ``outs[path]`` (a free name
            beside it with its suffix: the block creates the file).
        dirs: final folders, swapped in whole; ``outs[path]`` is an empty temporary folder beside each.
        remove: files (or folders) of an earlier run deleted with the commit, where this run writes none (a
            plot the earlier run had and this one has not).

    Raises:
        OutputError: an output could not be written (a temporary missing at the end, fsync or rename failed);
            it names the final output. Whatever the block raises.
        IsADirectoryError / NotADirectoryError: a final file is a folder, a final folder is a file.
    """
    finals = [Path(os.path.abspath(p)) for p in files]
    folder_finals = [Path(os.path.abspath(p)) for p in dirs]
    removes = [Path(os.path.abspath(p)) for p in remove]
    every = finals + folder_finals
    if len(set(every)) != len(every):
        raise ValueError(f"'files' and 'dirs' must name each output once, got {[str(p) for p in every]}")
    for p in finals:
        if p.is_dir():
            raise IsADirectoryError(f"'{p}' is a folder, expected a file name")
    for p in folder_finals:
        if p.exists() and not p.is_dir():
            raise NotADirectoryError(f"'{p}' exists and is not a folder")
    for folder in dict.fromkeys(p.parent for p in every + removes):
        recover(folder)
    temps: dict[Path, Path] = {}
    trash: dict[Path, Path] = {}
    journaled: list[bool] = []  # set by _commit once the journal is down: the temporaries are then the journal's
    with _sigterm_as_exit():
        try:
            for p in finals:
                temps[p] = _reserve(p)
            for p in folder_finals:
                temps[p] = Path(tempfile.mkdtemp(prefix=f".{p.name}{TEMP_MARK}{_owner()}-", dir=p.parent))
                trash[p] = Path(str(temps[p]) + "-old")
            yield OutputSet(temps, set(folder_finals))
            _commit(temps, trash, [r for r in removes if r not in temps], journaled)
        finally:
            if not journaled:
                for t in temps.values():
                    _remove(t)


def _commit(temps: dict[Path, Path], trash: dict[Path, Path], removes: list[Path], journaled: list[bool]) -> None:
    """fsync the temporaries, journal, rename; ``journaled`` gets an entry once the renames may begin (from then
    on the temporaries are the journal's to rename, not the caller's to delete)."""
    for final, temp in temps.items():
        try:
            if final in trash:
                _fsync_tree(temp)
                os.chmod(temp, 0o777 & ~_umask())
                continue
            if not temp.is_file():
                raise FileNotFoundError(f"the writer wrote nothing (no file at {temp})")
            _fsync_file(temp)
            os.chmod(temp, 0o666 & ~_umask())
        except OSError as err:
            raise OutputError(final, err.strerror or str(err), err.errno) from err
    removes = [r for r in removes if os.path.lexists(r)]
    if len(temps) == 1 and not trash and not removes:  # one file: one rename, atomic without a journal
        (final, temp), = temps.items()
        with _signals_deferred():
            try:
                os.replace(temp, final)
            except OSError as err:
                raise OutputError(final, err.strerror or str(err), err.errno) from err
            journaled.append(True)
        _fsync_dir(final.parent)
        return
    entries = [(t, f, trash.get(f)) for f, t in temps.items()]
    for folder in dict.fromkeys(t.parent for t in temps.values()):
        _fsync_dir(folder)
    with _signals_deferred():
        try:
            journals = _write_journals(entries, removes)
        except OSError as err:
            where = next(iter(temps))
            raise OutputError(where, f"cannot write the output set's journal ({err.strerror or err})",
                              err.errno) from err
        journaled.append(True)
        try:
            old = _roll_forward(journals[0])
        except OSError as err:  # the journals stay: the next run here completes the set
            raise OutputError(err.filename or next(iter(temps)), f"{err.strerror or err} while renaming the "
                              f"outputs into place; the next torchsil run writing here completes them",
                              err.errno, partial=True) from err
        for o in old:
            _remove(o)


# ------------------------------------------------------------------------------------------------ locks
@contextlib.contextmanager
def output_lock(paths: Iterable[str | os.PathLike]) -> Iterator[None]:
    """Hold an exclusive lock on each output in ``paths`` (a file or a folder) for the block; refuse at once if
    another process holds one.

    The lock is ``fcntl.flock`` on ``.<name>.lock`` beside the output (holding the holder's pid, which the refusal
    names); the file is removed on release. Missing folders above the outputs are created (and removed again on
    release if still empty). Once locked, :func:`recover` runs in each output's folder (and inside an output that
    is a folder). Where the platform has no ``flock`` the block runs unlocked.

    Raises:
        OutputBusy: another process holds the lock of one of ``paths``.
        OSError: a lock file cannot be created (the folder is not writable, the disk is full).
    """
    targets = sorted(dict.fromkeys(Path(os.path.abspath(p)) for p in paths))
    with contextlib.ExitStack() as stack:
        for target in targets:
            stack.enter_context(_one_lock(target))
        for target in targets:
            recover(target.parent)
            if target.is_dir():
                recover(target)
        yield


def _make_parents(folder: Path) -> list[Path]:
    made: list[Path] = []
    probe = folder
    while not probe.exists() and probe.parent != probe:
        made.append(probe)
        probe = probe.parent
    folder.mkdir(parents=True, exist_ok=True)
    return made  # innermost first


@contextlib.contextmanager
def _one_lock(target: Path) -> Iterator[None]:
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    made = _make_parents(target.parent)
    lock = target.parent / f".{target.name or 'root'}{LOCK_SUFFIX}"
    fd = -1
    try:
        while True:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                text = os.pread(fd, 32, 0).decode(errors="replace").strip()
                os.close(fd)
                fd = -1
                raise OutputBusy(target, int(text) if text.isdigit() else None) from None
            except OSError:  # no locks on this file system (some network mounts): run unlocked
                break
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(lock))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the holder removed the file between our open and lock: lock the new one
            fd = -1
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        if fd >= 0:
            with contextlib.suppress(OSError):
                if os.path.samestat(os.fstat(fd), os.stat(lock)):
                    os.unlink(lock)  # while still holding it: a waiting opener sees the inode change and retries
            os.close(fd)
        for folder in made:
            try:
                folder.rmdir()
            except OSError:
                break


@contextlib.contextmanager
def scratch_dir(folder: str | os.PathLike) -> Iterator[Path]:
    """A temporary folder in ``folder`` (owner-named: :func:`recover` removes it after a kill), removed at the end;
    for writers that write fixed names into a folder, whose files are then moved into an :func:`output_set`."""
    tmp = Path(tempfile.mkdtemp(prefix=f".scratch{TEMP_MARK}{_owner()}-", dir=folder))
    try:
        yield tmp
    finally:
        _remove(tmp)


def check_writable(folder: str | os.PathLike) -> None:
    """Create and remove a temporary file in ``folder`` itself (an existing folder): OSError if that fails."""
    fd, name = tempfile.mkstemp(prefix=f".probe{TEMP_MARK}{_owner()}-", dir=folder)
    os.close(fd)
    os.unlink(name)


# ------------------------------------------------------------------------------------------------ read-backs
class _ReadBack(OSError):
    """A written file does not read back as it should (raised as an OSError so that ``OutputSet.writing`` names
    the output)."""

    def __init__(self, msg: str):
        super().__init__(msg)
        self.strerror = msg


def _size(path: Path) -> int:
    try:
        size = os.path.getsize(path)
    except FileNotFoundError:
        raise _ReadBack("nothing was written") from None
    if size == 0:
        raise _ReadBack("the file is empty (is the disk full?)")
    return size


def check_npz(path: str | os.PathLike, keys: Iterable[str]) -> None:
    """``path`` opens as an .npz holding ``keys``, every array readable (the zip's checksums checked)."""
    import zipfile

    import numpy as np

    _size(Path(path))
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = set(keys) - set(z.files)
            for k in z.files:
                z[k]
    except (ValueError, EOFError, zipfile.BadZipFile) as err:
        raise _ReadBack(f"the .npz does not read back ({err}; is the disk full?)") from None
    if missing:
        raise _ReadBack(f"the .npz lacks {sorted(missing)}")


def check_video(path: str | os.PathLike, frames: int) -> None:
    """OpenCV opens ``path``, counts ``frames`` frames and decodes the last one (VideoWriter fails silently)."""
    import cv2

    _size(Path(path))
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise _ReadBack("the video does not open (is the disk full?)")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if n != frames:
            raise _ReadBack(f"the video reads back with {n} of {frames} frames (is the disk full?)")
        cap.set(cv2.CAP_PROP_POS_FRAMES, frames - 1)
        ok, _ = cap.read()
        if not ok:
            raise _ReadBack(f"frame {frames - 1} of the video does not decode (is the disk full?)")
    finally:
        cap.release()


_PNG_HEAD, _PNG_TAIL = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"


def check_png(path: str | os.PathLike) -> None:
    """``path`` is a whole PNG: its signature first, the IEND chunk last."""
    size = _size(Path(path))
    with open(path, "rb") as fh:
        head = fh.read(8)
        fh.seek(max(0, size - 8))
        tail = fh.read(8)
    if head != _PNG_HEAD or tail != _PNG_TAIL:
        raise _ReadBack("the PNG is cut short or not a PNG (is the disk full?)")


def check_bvh(path: str | os.PathLike, frames: int) -> None:
    """``path`` parses as a BVH with ``frames`` motion rows of one width, all numbers finite (numpy only)."""
    import numpy as np

    _size(Path(path))
    text = Path(path).read_text(encoding="utf-8", errors="replace")
    head, sep, motion = text.partition("\nMOTION\n")
    lines = motion.splitlines()
    m = re.match(r"Frames:\s*(\d+)$", lines[0].strip()) if sep and lines else None
    if m is None or int(m.group(1)) != frames or len(lines) != frames + 2 or not head.startswith("HIERARCHY"):
        raise _ReadBack(f"the BVH does not read back with {frames} frames (is the disk full?)")
    try:
        rows = np.array([row.split() for row in lines[2:]], dtype=np.float64)
    except ValueError:
        raise _ReadBack("the BVH's motion rows do not parse (is the disk full?)") from None
    if rows.ndim != 2 or not np.isfinite(rows).all():
        raise _ReadBack("the BVH's motion rows do not parse (is the disk full?)")


def check_lines(path: str | os.PathLike, lines: int) -> None:
    """``path`` is UTF-8 text of exactly ``lines`` lines, the last one ended."""
    _size(Path(path))
    data = Path(path).read_bytes()
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        raise _ReadBack("the text does not read back as UTF-8 (is the disk full?)") from None
    n = data.count(b"\n")
    if n != lines or not data.endswith(b"\n"):
        raise _ReadBack(f"the text reads back with {n} of {lines} lines (is the disk full?)")


def check_json(path: str | os.PathLike) -> None:
    """``path`` parses as JSON."""
    _size(Path(path))
    try:
        json.loads(Path(path).read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError):
        raise _ReadBack("the JSON does not read back (is the disk full?)") from None
