"""Output paths checked before any work: the folders and files a command will write.

A command that writes (a plot, generated code, a study bundle, the reproduction's report)
checks its paths first, so that a typing error in ``--out`` costs nothing. Permissions are
tested both with :func:`os.access` and by creating (and removing) a trial entry, because the
permission bits do not tell the whole story (a read-only file system, a system folder such as
``/sys`` where even root cannot create files).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import ConfigError

__all__ = ["check_output_dir", "check_output_file", "plot_formats"]


def _fail(what, path, reason):
    raise ConfigError(f"cannot write to {what} {str(path)!r}: {reason}")


def _nearest_existing(p: Path) -> Path:
    """The path itself or its closest existing ancestor (``.`` for a relative path)."""
    q = p
    while not q.exists() and not q.is_symlink():
        if q.parent == q:
            break
        q = q.parent
    return q


def _trial_create(folder: Path, what, path) -> None:
    if not os.access(folder, os.W_OK | os.X_OK):
        _fail(what, path, f"no permission to create files in {str(folder)!r}")
    try:
        trial = tempfile.mkdtemp(prefix=".optdisc-write-test-", dir=folder)
        os.rmdir(trial)
    except OSError as exc:
        _fail(what, path, f"cannot create files in {str(folder)!r} "
                          f"({exc.strerror or exc})")


def check_output_dir(path, what: str = "output folder") -> Path:
    """Check that ``path`` is, or can be created as, a writable folder; nothing is created.

    Parameters
    ----------
    path : str or Path
    what : str
        How the path is named in the error (e.g. ``"--out"``).

    Raises
    ------
    ConfigError
        ``path`` is a file, lies under a file, or its folder (or closest existing ancestor)
        does not let us create entries.
    """
    p = Path(path)
    if str(path).strip() == "":
        _fail(what, path, "empty path")
    anchor = _nearest_existing(p.absolute())
    if anchor == p.absolute() and not anchor.is_dir():
        _fail(what, path, "it is a file, not a folder")
    if not anchor.is_dir():
        _fail(what, path, f"{str(anchor)!r} is a file, not a folder")
    _trial_create(anchor, what, path)
    return p


def plot_formats() -> tuple[str, ...]:
    """File extensions matplotlib can write (``"png"``, ``"pdf"``, ``"svg"``, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(sorted(FigureCanvasBase.get_supported_filetypes()))


def check_output_file(path, what: str = "output file", formats=None) -> Path:
    """Check that the file ``path`` can be written (its folder may still have to be created).

    Parameters
    ----------
    path : str or Path
    what : str
        How the path is named in the error (e.g. ``"--plot"``).
    formats : sequence of str, optional
        Allowed extensions without the dot (e.g. :func:`plot_formats`); default any.

    Raises
    ------
    ConfigError
        ``path`` is a folder, its extension is not one of ``formats``, or its folder fails
        :func:`check_output_dir`.
    """
    p = Path(path)
    if str(path).strip() == "" or p.name in ("", ".", ".."):
        _fail(what, path, "not a file name")
    if p.is_dir():
        _fail(what, path, "it is a folder, not a file")
    if formats is not None:
        ext = p.suffix[1:].lower()
        if ext not in formats:
            got = f"extension {p.suffix!r} is not a known format" if ext else "no extension"
            raise ConfigError(f"{what} {str(path)!r}: {got}; give one of "
                              + ", ".join(f".{f}" for f in formats))
    check_output_dir(p.parent if str(p.parent) else Path("."), what=f"{what} folder")
    return p
