"""One run at a time in a run folder: a lock file with its owner's pid.

Two runs in one ``--out`` would each replace the other's ``run.mcap``. A run takes the
folder's lock (``.jtservo.lock``, an advisory ``flock`` that the kernel releases when
the process ends, however it ends: no stale lock after a crash) before it writes
anything; a second run finds it held and is refused, having changed nothing (the lock
file is opened, never truncated, until the lock is ours).
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from jtservo.record.exceptions import RecordError

#: The lock file in a run folder.
LOCK_NAME = ".jtservo.lock"


class FolderBusyError(RecordError):
    """Another live run holds the folder."""

    def __init__(self, folder: Path, pid: str) -> None:
        self.folder, self.pid = folder, pid
        who = f"pid {pid}" if pid else "another process"
        super().__init__(f"{folder} is in use by another jtservo run ({who})")


class FolderLock:
    """Holds a run folder's lock from :meth:`acquire` to :meth:`release`.

    Args:
        folder: the run folder (it must exist).
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> None:
        """Takes the lock, and writes this process's pid in the file.

        Raises:
            FolderBusyError: another process holds it (the file is left as it is).
        """
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.read(fd, 32).decode(errors="replace").strip()
            os.close(fd)
            raise FolderBusyError(self.folder, pid) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        """Gives the lock back (the file stays: removing it would race a new owner)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> FolderLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


__all__ = ["LOCK_NAME", "FolderBusyError", "FolderLock"]
