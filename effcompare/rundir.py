"""Run folders that cannot mix or lose results.

A run never writes into its destination folder ``DIR`` directly:

- :func:`claimed` checks ``DIR`` before anything is computed (not a file, not under a file, its
  parent writable, empty unless ``--overwrite`` or the resume of a sweep) and takes the lock
  ``DIR.lock`` beside it (``fcntl.flock``, holding the pid): a second run aimed at the same
  ``DIR`` is refused at once with the first one's pid. The lock file is removed on release.
- :func:`staged` gives a folder ``.DIR.tmp-PID`` beside ``DIR``; when the writing is done it is
  moved into place whole (``os.replace``; with ``--overwrite`` the old folder is moved aside first
  and deleted after). A failed or interrupted run removes its staging folder, so nothing is left
  under the destination name; one a killed run left is removed by the next run that takes the lock.

``size`` keeps its finished chunks in its own state folder ``.DIR.partial/DIR`` beside ``DIR`` while
it runs (an interrupted sweep resumes from there); the finished sweep moves in as ``DIR`` with
its ``chunks/``, and a rerun with the same ``-o`` reuses them (see ``effcompare.sizing``).

Bad destinations raise :class:`~effcompare.errors.InputError` (exit 2), faults of the file system
while writing :class:`~effcompare.errors.RunError` (exit 1), each one sentence naming the path.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

from .errors import InputError, RunError

_HELD: dict[str, list] = {}  # lock file -> [fd, depth]: a process may claim its own folder again
# what an interrupted process removes on its way out (``abandon``): the folders it claimed (lock
# file -> (destination, the nearest folder that existed before)) and its staging folders (those
# not kept on failure)
_CLAIMS: dict[str, tuple[Path, Path]] = {}
_STAGES: set[Path] = set()
_KEPT: set[Path] = set()  # staging folders kept on failure (a sweep's state, to resume from)


def lock_path(dest: Path) -> Path:
    return dest.parent / f"{dest.name}.lock"


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def check(dest: Path, *, overwrite: bool = False, resumable: Callable[[Path], bool] | None = None) -> None:
    """InputError unless ``dest`` can be written: not a file, not under a file, its parent
    writable, empty (or ``overwrite``, or ``resumable(dest)`` true: the resume of a sweep)."""
    dest = Path(dest)
    if os.path.lexists(dest) and not dest.is_dir():
        raise InputError("-o names an existing file, not a folder: give a folder for the results", file=str(dest))
    base = _nearest_existing(dest.parent if dest.name else dest)
    if not base.is_dir():
        raise InputError(f"-o cannot be created: {base} is a file, not a folder", file=str(dest))
    if not os.access(base, os.W_OK | os.X_OK):
        raise InputError(f"-o cannot be created: the folder {base} is not writable", file=str(dest))
    if dest.is_dir():
        try:
            busy = any(dest.iterdir())
        except OSError as exc:
            raise InputError(f"-o cannot be read ({exc.strerror})", file=str(dest)) from None
        if busy and not overwrite and not (resumable is not None and resumable(dest)):
            raise InputError("-o already holds files: give a new or empty folder, or --overwrite to replace it whole",
                             file=str(dest))


@contextlib.contextmanager
def claimed(dest: Path, *, overwrite: bool = False,
            resumable: Callable[[Path], bool] | None = None) -> Iterator[Path]:
    """Check ``dest`` (:func:`check`) and hold its lock ``dest.lock`` for the block."""
    dest = Path(dest)
    check(dest, overwrite=overwrite, resumable=resumable)
    lock = lock_path(dest)
    key = os.path.abspath(lock)
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield dest
        finally:
            _HELD[key][1] -= 1
        return
    existing = _nearest_existing(dest.parent)
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"-o cannot be created ({exc.strerror})", file=str(dest)) from None
    try:
        fd = _acquire(lock, dest)
    except BaseException:
        _remove_created(dest.parent, existing)
        raise
    _HELD[key] = [fd, 1]
    _CLAIMS[key] = (dest, existing)
    try:
        check(dest, overwrite=overwrite, resumable=resumable)  # again, under the lock: a run may just have ended
        for stale in dest.parent.glob(f".{dest.name}.tmp-*"):  # left by a killed run (every writer holds the lock)
            shutil.rmtree(stale, ignore_errors=True)
        yield dest
    finally:
        del _HELD[key]
        _CLAIMS.pop(key, None)
        with contextlib.suppress(OSError):
            os.unlink(lock)
        os.close(fd)
        if not dest.exists():  # nothing was written: the folders made for it go again
            _remove_created(dest.parent, existing)


def _remove_created(folder: Path, existing: Path) -> None:
    """Remove the empty folders from ``folder`` up to (not including) ``existing``."""
    p = folder
    while p != existing and p != p.parent:
        try:
            p.rmdir()
        except OSError:
            return
        p = p.parent


def _acquire(lock: Path, dest: Path) -> int:
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise InputError(f"the lock file {lock} cannot be created ({exc.strerror})", file=str(dest)) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                os.close(fd)
                raise RunError(f"{lock}: the lock cannot be taken ({exc.strerror})") from None
            pid = os.read(fd, 64).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise InputError(f"-o is in use by another effcompare run (pid {pid}, lock {lock}): wait for it to "
                             "finish or give another folder", file=str(dest)) from None
        try:  # the file we locked is still the one under that name (a releasing run unlinks it)
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            return fd
        os.close(fd)


def publish(stage: Path, dest: Path) -> None:
    """Move the finished folder ``stage`` into place as ``dest``, replacing what is there whole."""
    try:
        if dest.is_dir() and any(dest.iterdir()):
            old = dest.parent / f".{dest.name}.old-{os.getpid()}"
            os.replace(dest, old)
            os.replace(stage, dest)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(stage, dest)  # onto nothing, or onto an empty folder
    except OSError as exc:
        raise RunError(f"{exc.filename or dest}: the results cannot be moved into place ({exc.strerror})") from None


@contextlib.contextmanager
def staged(dest: Path, holder: Path | None = None, *, keep_on_failure: bool = False) -> Iterator[Path]:
    """A folder to write the run into, ``holder/NAME`` (``NAME`` as ``dest``'s, so the report names
    the run as it will be; ``holder`` default ``.NAME.tmp-PID`` beside ``dest``). Moved into place
    whole when the block ends without an error; removed when it fails, unless ``keep_on_failure``
    (a sweep's state)."""
    dest = Path(dest)
    holder = Path(holder) if holder is not None else dest.parent / f".{dest.name}.tmp-{os.getpid()}"
    stage = holder / dest.name
    try:
        stage.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"{exc.filename or stage}: the output folder cannot be created ({exc.strerror})") from None
    (_KEPT if keep_on_failure else _STAGES).add(holder)
    try:
        yield stage
        publish(stage, dest)
        _STAGES.discard(holder)
        _KEPT.discard(holder)
        shutil.rmtree(holder, ignore_errors=True)
    except BaseException as exc:
        _STAGES.discard(holder)
        _KEPT.discard(holder)
        if not keep_on_failure:
            shutil.rmtree(holder, ignore_errors=True)
        if isinstance(exc, OSError):
            raise RunError(f"{exc.filename or stage}: the results cannot be written ({exc.strerror})") from None
        raise


def abandon() -> tuple[list[Path], list[Path]]:
    """Remove what this process's unfinished runs hold (for an interrupted process on its way
    out, from any thread): the staging folders, the lock files, and the folders made for a
    destination that was never written. Returns (the destinations given up, the state folders
    kept to resume from)."""
    for holder in list(_STAGES):
        shutil.rmtree(holder, ignore_errors=True)
    _STAGES.clear()
    given_up = []
    for lock, (dest, existing) in list(_CLAIMS.items()):
        with contextlib.suppress(OSError):
            os.unlink(lock)
        if not dest.exists():
            _remove_created(dest.parent, existing)
        given_up.append(dest)
    _CLAIMS.clear()
    return given_up, sorted(_KEPT)


def write_folder(dest: Path, write: Callable[[Path], object], *, overwrite: bool = False) -> Path:
    """Claim ``dest``, ``write(folder)`` into a staging folder and move it into place whole."""
    dest = Path(dest)
    with claimed(dest, overwrite=overwrite), staged(dest) as stage:
        write(stage)
    return dest


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all: into a temporary file beside it, then
    ``os.replace``d into place (its folder made if missing)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
