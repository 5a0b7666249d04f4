"""Atomic file writes: a temporary file in the target's folder, flushed to disk, then renamed.

Every file symform writes (results, CSV, metrics, reports, figures, verification, generated
C) goes through :func:`atomic_write`, so an interrupted or failing writer never leaves a
half-written file in place of a good one: the target is either the previous file, untouched,
or the complete new one. ``os.replace`` is atomic on POSIX and Windows when source and
target are on the same file system, which the temporary file in the same folder ensures.
The temporary name is unique (concurrent writers of the same target do not share it) and is
removed when the writer fails.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import IO, Callable

__all__ = ["atomic_write", "write_text", "write_bytes"]

# the process's umask, read once: new files get the permissions open() would give them
_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write(path: str | Path, write: Callable[[IO], None], *, binary: bool = True,
                 encoding: str | None = "utf-8") -> Path:
    """Write ``path`` by calling ``write(fh)`` on a temporary file, then renaming it into place.

    Parameters
    ----------
    path : str or Path
        The target; its folder must exist.
    write : callable
        Receives the open temporary file (binary, or text with ``encoding``) and writes the
        whole content. If it raises, the target is left as it was and the exception propagates.
    binary : bool
        Open the temporary file in binary (default) or text mode.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with (os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding=encoding, newline="")) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """``path.write_text(text)``, atomically."""
    return atomic_write(path, lambda fh: fh.write(text), binary=False, encoding=encoding)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """``path.write_bytes(data)``, atomically."""
    return atomic_write(path, lambda fh: fh.write(data))
