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

__all__ = ["exclusive_writer", "lock_path"]


def lock_path(output: str | Path) -> Path:
    """The lock file of ``output``: ``<parent>/.<name>.lock``."""
    output = Path(output).absolute()
    return output.parent / f".{output.name}.lock"


@contextmanager
def exclusive_writer(output: str | Path, what: str = "output") -> Iterator[Path]:
    """Hold the exclusive writer lock of ``output`` for the ``with`` block.

    Raises:
        LockError: another process holds it (names ``output`` and the holder's pid when known), or
            the lock file cannot be created (names the folder).
    """
    path = lock_path(output)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise LockError(f"cannot create the lock file {path} for {what} {output}: {exc.strerror}; "
                        "pick a writable location") from exc
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise LockError(f"{what} {output} is being written by another process (pid {holder}, lock {path}); "
                            "wait for it to finish or pick another path") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield path
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
