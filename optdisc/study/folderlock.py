"""An exclusive lock on a study's result folder, naming its holder.

A run takes the lock before it reads or writes anything in the folder, and holds it to the
end. The lock is an advisory ``flock`` on the file ``.optdisc.lock`` in the folder: the kernel
releases it when the holder exits in any way (kill -9 included), so a lock can never be left
held by a dead process. The file records the holder (PID, host, start time, command); a second
run is refused at once with that record, and a record left by a process that no longer holds
the lock (a killed run) is taken over with a note. ``flock`` works across the hosts of an NFS
mount on Linux (it is mapped to POSIX byte-range locks there).

Examples
--------
>>> import tempfile
>>> folder = tempfile.mkdtemp()
>>> with FolderLock(folder, command="example") as lock:
...     read_holder(folder)["command"]
'example'
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import json
import os
import socket
from pathlib import Path

from ..errors import BundleError, FolderLockedError

__all__ = ["LOCK_NAME", "FolderLock", "check_unlocked", "read_holder", "describe_holder"]

#: File name of the lock in a result folder.
LOCK_NAME = ".optdisc.lock"

def read_holder(folder) -> dict | None:
    """The holder record in ``folder``'s lock file (``None`` when there is none).

    The record is left in place when its holder exits without releasing the lock, so a
    record says who holds or last held the lock; :class:`FolderLock` tells the two apart.
    """
    try:
        text = (Path(folder) / LOCK_NAME).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    try:
        rec = json.loads(text)
    except json.JSONDecodeError:
        return None
    return rec if isinstance(rec, dict) else None


def describe_holder(rec: dict | None) -> str:
    """``"PID 123 on host h, started 2026-01-01T10:00:00+00:00 (optdisc run ...)"``."""
    if not rec:
        return "a process that has not recorded itself yet"
    text = f"PID {rec.get('pid')} on host {rec.get('host')}, started {rec.get('started')}"
    if rec.get("command"):
        text += f" ({rec['command']})"
    return text


def _try_lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except (BlockingIOError, PermissionError):  # EWOULDBLOCK; EACCES on some NFS clients
        return False
    return True


def _locked_message(folder: Path) -> str:
    return (f"output folder {str(folder)!r} is in use by another run: "
            f"{describe_holder(read_holder(folder))}. Wait for it to finish, or choose "
            "another --out")


def check_unlocked(folder) -> None:
    """Refuse at once when another process holds ``folder``'s lock (a quick probe before
    the slower checks of a run; taking the lock is still :class:`FolderLock`'s job).

    Raises
    ------
    FolderLockedError
        The lock is held; the message names the holder.
    """
    path = Path(folder) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError:  # no lock file (or unreadable): nothing to probe
        return
    try:
        if not _try_lock(fd):
            raise FolderLockedError(_locked_message(Path(folder)))
    finally:
        os.close(fd)  # releases the probe's lock


class FolderLock:
    """Exclusive lock on a result folder (see the module docstring).

    Parameters
    ----------
    folder : path
        An existing folder.
    command : str, optional
        What holds the lock, recorded for the message a second run prints.

    Attributes
    ----------
    note : str
        Set by :meth:`acquire` when a stale record of a dead holder was taken over.

    Raises
    ------
    FolderLockedError
        On :meth:`acquire`: another process holds the lock; the message names it.
    BundleError
        The lock file cannot be created or written (the folder is not writable).
    """

    def __init__(self, folder, command: str = ""):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.command = command
        self.note = ""
        self._fd = None

    def acquire(self) -> FolderLock:
        for _ in range(10):  # retried only when the lock file was replaced under us
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise BundleError(f"cannot create the lock file {str(self.path)!r} (is the "
                                  f"folder writable?): {exc}") from None
            try:
                locked = _try_lock(fd)
            except OSError as exc:
                os.close(fd)
                raise BundleError(f"cannot lock {str(self.path)!r}: {exc}") from None
            if not locked:
                os.close(fd)
                raise FolderLockedError(_locked_message(self.folder))
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # locked a file that was just removed: lock the new one
        else:  # pragma: no cover - needs a hostile process replacing the file in a loop
            raise BundleError(f"cannot lock {str(self.path)!r}: the file keeps changing")
        old = read_holder(self.folder)
        if old:
            self.note = (f"taking over the lock of {describe_holder(old)}, which no longer "
                         "holds it (a run that was killed or crashed)")
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "command": self.command,
        }
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(me) + "\n").encode(), 0)
            os.fsync(fd)
        except OSError as exc:
            os.close(fd)
            raise BundleError(f"cannot write the lock file {str(self.path)!r}: {exc}") \
                from None
        self._fd = fd
        self.holder = me
        return self

    def release(self) -> None:
        """Empty the record and release the lock (the file stays, so no other run can be left
        locking a removed file)."""
        if self._fd is None:
            return
        try:
            os.ftruncate(self._fd, 0)
        except OSError:
            pass  # the record of a released lock is taken over with a note
        os.close(self._fd)  # closing the descriptor releases the flock
        self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
