"""One writer per output: an exclusive ``fcntl.flock`` on a lock file beside the output.

A dataset root (``hclm-record``) or a rerun recording (``hclm-eval --rerun``, ``hclm-demo``) has
one writer at a time. :func:`exclusive_writer` takes a non-blocking exclusive lock on
``<parent>/.<name>.lock`` (beside the output, because ``LeRobotDataset.create`` needs the root
itself not to exist yet — LeRobot locks its bucket caches the same way); a second writer gets a
:class:`~hclm_lerobot.errors.LockError` naming the output at once instead of racing the first one.

The kernel drops the lock when the process ends, however it ends (SIGKILL, power cut), so a stale
lock file never blocks a later run; the file itself stays (deleting it would let two writers lock
two different files of the same name).
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hclm_lerobot.errors import LockError

__all__ = ["WriterLock", "claim_output", "exclusive_writer", "lock_path"]


def lock_path(output: str | Path) -> Path:
    """The lock file of ``output``: ``<parent>/.<name>.lock``."""
    output = Path(output).absolute()
    return output.parent / f".{output.name}.lock"


class WriterLock:
    """The exclusive writer lock of ``output`` (:meth:`acquire` / :meth:`release`, or ``with``).

    ``what`` names the output in the error (e.g. ``"--rerun recording"``, ``"dataset"``). The lock
    is also released when the object is garbage collected or the process ends.
    """

    def __init__(self, output: str | Path, what: str = "output") -> None:
        self.output = Path(output)
        self.what = what
        self.path = lock_path(output)
        self._fd: int | None = None

    def acquire(self) -> "WriterLock":
        """Take the lock without waiting.

        Raises:
            LockError: another process holds it (names the output and the holder's pid), or the
                lock file cannot be created (names the folder).
        """
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise LockError(f"{self.what} {self.output}: cannot create {self.path} ({exc.strerror}); "
                            "pick a writable location") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise LockError(f"{self.what} {self.output} is being written by another process (pid {holder}, lock "
                            f"{self.path}); wait for it to finish or pick another path") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def __enter__(self) -> "WriterLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self) -> None:
        try:
            self.release()
        except Exception:  # interpreter shutdown: the kernel drops the lock with the process anyway
            pass


@contextmanager
def exclusive_writer(output: str | Path, what: str = "output") -> Iterator[Path]:
    """Hold the exclusive writer lock of ``output`` for the ``with`` block (:class:`WriterLock`)."""
    with WriterLock(output, what) as lock:
        yield lock.path


def claim_output(path: str | Path, flag: str) -> WriterLock:
    """Lock ``path`` for this process and make sure it can be written; the caller releases the lock.

    Raises:
        LockError: another process writes ``path``, or its folder cannot hold the lock file.
        ConfigError: ``path`` is a folder or cannot be opened for writing (names ``flag`` and ``path``).
    """
    from hclm_lerobot.errors import ConfigError

    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{flag} {path} is a folder; give a file path (e.g. {path / 'run.rrd'})")
    lock = WriterLock(path, flag).acquire()
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        lock.release()
        raise ConfigError(f"{flag} {path}: cannot write it ({exc.strerror}); pick a writable path") from None
    return lock
