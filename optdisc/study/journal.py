"""The journal of a study folder: one self-contained JSON line per finished task, fsynced.

A study's finished work lives in ``journal.jsonl`` in its result folder. Each record is one
line of JSON, written by a single ``write`` on a file opened for appending, then flushed and
fsynced before the task counts as finished, so a crash at any moment (kill -9, a power loss, a
full disk) loses at most the tasks still running. A torn last line (a crash in the middle of a
write) is detected when the journal is read and ignored; :class:`Journal` cuts it off before
appending. Every other file of the bundle is derived from the journal and replaced atomically
(:func:`optdisc.study.bundle.write_bundle`: written into a staging folder next to them, fsynced,
then renamed into place), so a reader sees either the previous file or the new one, never a
part of one.

Each record carries ``"type"``:

- ``"run"``: a run started (study identity and name, PID, host, start time, command);
- ``"task"``: a finished task (its id, settings key, kind, settings, status, result or error,
  wall time, the study identity and the time it finished);
- ``"response"``: a finished step-response simulation, keyed by a hash of its settings.

References
----------
The write-then-fsync-then-rename pattern: Pillai et al., "All File Systems Are Not Created
Equal", OSDI 2014 (which operations survive a crash, and why the folder is fsynced too).

Examples
--------
>>> import tempfile, pathlib
>>> folder = pathlib.Path(tempfile.mkdtemp())
>>> with Journal(folder / JOURNAL_NAME) as j:
...     j.append({"type": "task", "id": "fs35-ab2", "status": "ok"})
>>> [r["id"] for r in read_journal(folder / JOURNAL_NAME).records]
['fs35-ab2']
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from ..errors import BundleError
from ..serialize import dumps

__all__ = [
    "JOURNAL_NAME",
    "JournalContents",
    "Journal",
    "read_journal",
    "fsync_folder",
]

#: File name of the journal in a study's result folder.
JOURNAL_NAME = "journal.jsonl"


@dataclass(frozen=True)
class JournalContents:
    """What a journal holds.

    Attributes
    ----------
    records : tuple of dict
        The readable records, in the order they were written.
    complete_bytes : int
        Length of the journal up to the end of its last complete line.
    torn : bool
        The file ends in a line without its newline or that is not JSON (a write cut off by a
        crash); it is not among ``records``.
    bad_lines : tuple of int
        Line numbers (from 1) of other unreadable lines, skipped.
    """

    records: tuple[dict, ...]
    complete_bytes: int
    torn: bool
    bad_lines: tuple[int, ...] = ()


def _parse(data: bytes) -> JournalContents:
    records, bad = [], []
    lines = data.split(b"\n")
    # the last element is b"" when the file ends with a newline, else a torn line
    tail = lines.pop()
    torn = bool(tail.strip())
    complete = len(data) - len(tail)
    for i, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError):
            rec = None
        if not isinstance(rec, dict):
            bad.append(i)
            continue
        records.append(rec)
    return JournalContents(tuple(records), complete, torn, tuple(bad))


def read_journal(path) -> JournalContents:
    """Read a journal; a missing file is an empty journal.

    Raises
    ------
    BundleError
        The file exists but cannot be read.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        return JournalContents((), 0, False)
    except OSError as exc:
        raise BundleError(f"cannot read the journal {str(p)!r}: {exc}") from None
    return _parse(data)


def fsync_folder(folder) -> None:
    """fsync a folder, so that the names created or renamed in it survive a crash."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # pragma: no cover - e.g. a platform without folder descriptors
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse fsync on folders
        pass
    finally:
        os.close(fd)


class Journal:
    """A journal open for appending. The caller holds the folder's lock
    (:class:`optdisc.study.folderlock.FolderLock`), so no other process writes to it.

    Opening reads the records (:attr:`contents`) and cuts off a torn last line, so that the
    next record starts on a line of its own.

    Parameters
    ----------
    path : path
        The journal file (created, with its folder entry fsynced, if missing).

    Raises
    ------
    BundleError
        The journal cannot be read, created or repaired.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.contents = read_journal(self.path)
        existed = self.path.exists()
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as exc:
            raise BundleError(f"cannot open the journal {str(self.path)!r} for writing: "
                              f"{exc}") from None
        try:
            size = os.fstat(self._fd).st_size
            if size != self.contents.complete_bytes:  # a torn last line
                os.ftruncate(self._fd, self.contents.complete_bytes)
                os.fsync(self._fd)
        except OSError as exc:
            os.close(self._fd)
            raise BundleError(f"cannot repair the torn last line of {str(self.path)!r}: "
                              f"{exc}") from None
        self._size = self.contents.complete_bytes
        if not existed:
            fsync_folder(self.path.parent)

    def append(self, record: dict) -> None:
        """Append ``record`` as one line of strict JSON (:func:`optdisc.serialize.dumps`:
        NaN and infinities as null) and fsync it.

        Raises
        ------
        BundleError
            The write failed (e.g. ENOSPC); a partly written line is cut off again, so the
            journal holds exactly the records appended before.
        """
        # the one serializer: numpy values as plain ones, non-finite floats as null (strict
        # JSON), so no value of a result can stop a run here
        line = (dumps(record, separators=(",", ":")) + "\n").encode()
        try:
            view = memoryview(line)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
            os.fsync(self._fd)
        except OSError as exc:
            try:
                os.ftruncate(self._fd, self._size)
            except OSError:
                pass  # a torn line is ignored on reading all the same
            raise BundleError(f"cannot write to the journal {str(self.path)!r}: {exc}") \
                from None
        self._size += len(line)

    def reset(self) -> None:
        """Empty the journal (a forced re-run starts afresh)."""
        try:
            os.ftruncate(self._fd, 0)
            os.fsync(self._fd)
        except OSError as exc:
            raise BundleError(f"cannot empty the journal {str(self.path)!r}: {exc}") from None
        self._size = 0
        self.contents = JournalContents((), 0, False)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
