"""Atomic writes: an artifact appears under its final name only once it is complete. Cache entry
locks: of the runs that need one entry at once, one builds it while the others wait, then reuse it."""

from __future__ import annotations

import errno
import json
import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: entries are built without locks
    fcntl = None  # type: ignore[assignment]


def current_umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it into place on success, delete it on failure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes it private (0600); results are not
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_json(path: str | os.PathLike, obj: object) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _acquire(entry: Path, progress: bool) -> int | None:
    """Lock ``<entry>.lock`` (``flock``, exclusive), saying once on stderr if another run holds it.

    The kernel drops a flock when its holder exits, however it dies (SIGKILL too), so a lock is
    never stale. The file is unlinked on release (``_release``), so a run that locked a file
    which meanwhile left its name retries on the file now there. A signal while waiting raises
    (Ctrl-C and ``snocp.util.interrupts``' SIGTERM: KeyboardInterrupt). ``None``: no lock, where
    the cache cannot be written (it is only read) or there is no flock."""
    if fcntl is None:
        return None
    lock = entry.with_name(entry.name + ".lock")
    said = False
    while True:
        try:
            entry.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock, os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o666)  # (flock needs no write)
        except OSError as exc:
            if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
                return None
            raise
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if progress and not said:
                    print(f"waiting for {entry}: another snocp run is building it", file=sys.stderr, flush=True)
                    said = True
                fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                if os.path.samestat(os.fstat(fd), os.stat(lock)):
                    return fd
            except FileNotFoundError:
                pass
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)  # released and unlinked meanwhile: lock the file now there


def _release(entry: Path, fd: int | None) -> None:
    if fd is not None:
        with suppress(OSError):  # (before unlocking: see _acquire; kept in a read-only cache)
            entry.with_name(entry.name + ".lock").unlink()
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextmanager
def entry_lock(entry: str | os.PathLike, progress: bool = True) -> Iterator[None]:
    """Hold the lock of the cache entry ``entry`` (a file or directory that one run builds).

    Two runs that need the same missing artifact would otherwise both build it; with the lock
    the second waits (one line on stderr if ``progress``), and on getting it finds the artifact
    there to reuse. Check whether the entry exists only once the lock is held."""
    entry = Path(entry)
    fd = _acquire(entry, progress)
    try:
        yield
    finally:
        _release(entry, fd)


class LockChain:
    """Entry locks taken hand over hand, in the order the entries are built: ``take`` locks the
    next entry before releasing the one held. A run that built an entry (data) then holds the
    lock of the next one (the model trained on it) before any other run can look at it, so the
    other runs wait and reuse it, rather than find it missing and build it too. The locks are
    always taken in the one order (data, model, members, export, rounds), so runs never deadlock."""

    def __init__(self, progress: bool = True) -> None:
        self.progress = progress
        self._held: tuple[Path, int | None] | None = None

    def take(self, entry: str | os.PathLike) -> None:
        entry = Path(entry)
        if self._held is not None and self._held[0] == entry:
            return
        fd = _acquire(entry, self.progress)
        self.release()
        self._held = (entry, fd)

    def release(self) -> None:
        if self._held is not None:
            held, self._held = self._held, None
            _release(*held)

    def __enter__(self) -> LockChain:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
